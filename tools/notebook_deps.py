"""Which library modules each notebook imports, transitively: the notebooks' prerequisites, as a make fragment.

The Makefile runs it (``make`` regenerates the fragment whenever a notebook or a library module is newer than
it, or the set of those files changed)::

    python tools/notebook_deps.py --package growlib --output data/<scale>/.notebook-deps.mk \\
        [--skip 02_run_hpo=growlib/plots.py] notebooks/00_prepare_envs.py ... growlib/__init__.py growlib/envs.py ...

Every FILE is either a module of the package (under ``--package``) or a notebook (any other file; a jupytext
py:percent notebook is plain Python). Sources are parsed with :mod:`ast`, never imported. A notebook depends on
every package module it imports and, recursively, every module those import:

* ``import growlib.x``, ``from growlib import x, y`` (``y`` counts where it is a module), ``from growlib.x import
  name``, relative imports inside the package (``from . import x``, ``from .x import name``), and
  ``importlib.import_module("growlib.x")`` / ``__import__("growlib.x")`` with a literal name;
* importing ``growlib.x`` runs ``growlib/__init__.py`` (and ``growlib/sub/__init__.py`` for ``growlib.sub.x``)
  first, so those count too, with everything they import;
* imports anywhere in a file count (inside functions and ``try`` blocks too), except under ``if TYPE_CHECKING:``,
  which never runs.

``--skip NOTEBOOK=MODULE`` computes NOTEBOOK's closure as if it did not import MODULE (nor what only MODULE
imports): the Makefile keeps the HPO notebook from rerunning for a change to its presentation helpers.

The fragment defines, per notebook stem, ``NB_DEPS_<stem> := <module files>``, plus ``NB_DEPS_INPUTS`` (the
FILEs, as given) and ``NB_DEPS_SKIP`` (the ``--skip`` specs), which the Makefile compares with the current
ones to regenerate the fragment when a file was added, removed or renamed. Without ``--output`` it prints the
fragment. Only the standard library is used.
"""

from __future__ import annotations

import argparse
import ast
import os
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

_IMPORT_FUNCS = frozenset({"import_module", "__import__"})


def module_name(path: Path, package_dir: Path) -> str:
    """Dotted name of a module file under `package_dir`: ``growlib/x.py`` -> ``growlib.x``,
    ``growlib/__init__.py`` -> ``growlib``, ``growlib/sub/y.py`` -> ``growlib.sub.y``."""
    rel = path.with_suffix("").relative_to(package_dir.parent)
    parts = rel.parts[:-1] if rel.parts[-1] == "__init__" else rel.parts
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


class _Imports(ast.NodeVisitor):
    """Collects the dotted names a source file imports (relative ones resolved against `package`)."""

    def __init__(self, package: str | None) -> None:
        self.package = package  # the package a relative import is relative to; None: not in a package
        self.names: set[str] = set()  # imported modules, and `from X import y` as X.y (y may be a module)
        self.bases: set[str] = set()  # names that must be modules (not attributes)

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for child in node.orelse:
                self.visit(child)
        else:
            self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self.names.add(alias.name)
            self.bases.add(alias.name)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            if self.package is None:
                return
            parts = self.package.split(".")
            if node.level - 1 >= len(parts):
                return  # beyond the top-level package: an ImportError at run time
            base = ".".join(parts[: len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
        elif node.module:
            base = node.module
        else:
            return
        self.names.add(base)
        self.bases.add(base)
        self.names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
        if name in _IMPORT_FUNCS and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str) and not node.args[0].value.startswith("."):
            self.names.add(node.args[0].value)
            self.bases.add(node.args[0].value)
        self.generic_visit(node)


def _prefixes(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]


def direct_imports(source: Path, modules: Mapping[str, Path], *, package: str | None = None) -> set[str]:
    """The package modules (dotted names, keys of `modules`) that `source` imports directly, parent packages
    included. A file that does not parse imports every module (it cannot be trusted to import fewer)."""
    try:
        tree = ast.parse(source.read_text(encoding="utf-8"), filename=str(source))
    except (SyntaxError, UnicodeDecodeError, ValueError) as err:
        print(f"notebook_deps: {source}: cannot parse ({err}); assuming it imports every module", file=sys.stderr)
        return set(modules)
    visitor = _Imports(package)
    visitor.visit(tree)
    top = {name.split(".")[0] for name in modules}
    found: set[str] = set()
    for name in visitor.names:
        found.update(p for p in _prefixes(name) if p in modules)
    for name in sorted(visitor.bases):
        if name.split(".")[0] in top and name not in modules:
            print(f"notebook_deps: {source}: imports {name}, which is no module here (ignored)", file=sys.stderr)
    return found


def dependencies(notebooks: Iterable[Path], module_files: Iterable[Path], package_dir: Path,
                 skip: Mapping[str, Iterable[Path]] | None = None) -> dict[str, list[Path]]:
    """For each notebook (by file stem), the module files it imports, transitively, sorted by path.
    `skip` maps a notebook stem to module files whose imports are not followed for that notebook."""
    modules = {module_name(path, package_dir): path for path in module_files}
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        graph[name] = direct_imports(path, modules, package=package or None) - {name}
    by_path = {os.path.normpath(p): n for n, p in modules.items()}
    out: dict[str, list[Path]] = {}
    for notebook in notebooks:
        skipped = {by_path[os.path.normpath(p)] for p in (skip or {}).get(notebook.stem, ()) if
                   os.path.normpath(p) in by_path}
        seen: set[str] = set()
        todo = sorted(direct_imports(notebook, modules) - skipped)
        while todo:
            name = todo.pop()
            if name not in seen:
                seen.add(name)
                todo.extend(graph[name] - seen - skipped)
        out[notebook.stem] = sorted((modules[n] for n in seen), key=lambda p: p.as_posix())
    return out


def fragment(deps: Mapping[str, Sequence[Path]], inputs: Sequence[str], skips: Sequence[str]) -> str:
    """The make fragment: ``NB_DEPS_<stem> := files`` per notebook, and the inputs it was computed from."""
    lines = ["# Generated by tools/notebook_deps.py (do not edit): the growlib modules each notebook imports,",
             "# transitively. The Makefile regenerates it when a notebook or module changes, appears or goes.",
             f"NB_DEPS_INPUTS := {' '.join(inputs)}",
             f"NB_DEPS_SKIP := {' '.join(skips)}"]
    lines += [f"NB_DEPS_{stem} := {' '.join(p.as_posix() for p in files)}".rstrip() for stem, files in
              sorted(deps.items())]
    return "\n".join(lines) + "\n"


def _write(path: Path, text: str) -> None:
    """Write atomically: an interrupted run never leaves a partial fragment that looks up to date."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make the fragment unreadable to the rest of a group
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="notebooks and the package's module files")
    parser.add_argument("--package", default="growlib", help="the package folder (default: growlib)")
    parser.add_argument("--output", help="the make fragment to write (default: print it)")
    parser.add_argument("--skip", action="append", default=[], metavar="NOTEBOOK=MODULE",
                        help="do not follow MODULE (a module file) for NOTEBOOK (a notebook stem); repeatable")
    args = parser.parse_args(argv)
    package_dir = Path(os.path.normpath(args.package))
    module_files, notebooks = [], []
    for f in args.files:
        path = Path(os.path.normpath(f))
        (module_files if path.suffix == ".py" and package_dir in path.parents else notebooks).append(path)
    skip: dict[str, list[Path]] = {}
    for spec in args.skip:
        stem, sep, module = spec.partition("=")
        if not sep or not stem or not module:
            parser.error(f"--skip wants NOTEBOOK=MODULE, got {spec!r}")
        skip.setdefault(stem, []).append(Path(module))
    text = fragment(dependencies(notebooks, module_files, package_dir, skip), args.files, args.skip)
    if args.output:
        _write(Path(args.output), text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
