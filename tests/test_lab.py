"""`make lab`: JupyterLab from .venv opens the py:percent notebooks as notebooks (jupytext) and runs them.

A module fixture starts the real target (`make lab`, with a token, on a free loopback port, its user
settings, runtime files and GROWLIB_ROOT in a temporary folder) and stops it whatever happens. The
default-tier tests talk to the server's REST and kernel websocket APIs; the slow one opens JupyterLab in
Debian's headless chromium.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((REPO / "notebooks").glob("[0-9][0-9]_*.py"))
CHEAPEST = "00_prepare_envs"
"""Executed through a kernel of the server (~10 s at scale=ci)."""
START_TIMEOUT = 90


@dataclass(frozen=True)
class Lab:
    """A running `make lab` server."""

    url: str
    """http://127.0.0.1:<port>"""
    token: str
    root: Path
    """GROWLIB_ROOT of the server's kernels (a temporary folder)."""
    log: Path

    def api(self, method: str, path: str, body: dict | None = None, timeout: float = 30) -> dict | list | None:
        """One REST call; returns the decoded JSON (None for an empty reply)."""
        req = urllib.request.Request(
            f"{self.url}{path}", method=method, data=None if body is None else json.dumps(body).encode(),
            headers={"Authorization": f"token {self.token}", "Content-Type": "application/json"},
        )
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            data = resp.read()
        return json.loads(data) if data else None


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab(tmp_path_factory) -> Iterator[Lab]:
    tmp = tmp_path_factory.mktemp("lab")
    port, token = _free_port(), secrets.token_hex(16)
    env = {
        **os.environ,
        "GROWLIB_ROOT": str(tmp / "root"),  # the kernels inherit the server's environment
        "OMP_NUM_THREADS": "1",
        "JUPYTER_CONFIG_DIR": str(tmp / "config"),  # no user config of this machine (~/.jupyter)
        "JUPYTER_RUNTIME_DIR": str(tmp / "runtime"),
        "JUPYTERLAB_SETTINGS_DIR": str(tmp / "settings"),
        "JUPYTERLAB_WORKSPACES_DIR": str(tmp / "workspaces"),
    }
    args = f"--no-browser --IdentityProvider.token={token} --ServerApp.port_retries=0"
    log = tmp / "lab.log"
    with open(log, "w") as out:
        # -o: never rebuild .venv from inside a test
        proc = subprocess.Popen(["make", "-s", "-C", str(REPO), "-o", ".venv/.installed", "lab", f"LAB_PORT={port}",
                                 f"LAB_ARGS={args}"], stdout=out, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
    server = Lab(f"http://127.0.0.1:{port}", token, tmp / "root", log)
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            if proc.poll() is not None:
                pytest.fail(f"make lab exited with {proc.returncode}:\n{log.read_text()}")
            try:
                server.api("GET", "/api/status", timeout=5)
                break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                if time.monotonic() > deadline:
                    pytest.fail(f"JupyterLab did not answer within {START_TIMEOUT} s:\n{log.read_text()}")
                time.sleep(0.5)
        yield server
    finally:
        try:  # kernels first (the server would too, on SIGTERM; this also covers a server that hangs)
            for k in server.api("GET", "/api/kernels", timeout=5) or []:
                server.api("DELETE", f"/api/kernels/{k['id']}", timeout=10)
        except Exception:
            pass
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)  # make and jupyter share the session started above
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # anything of that group still alive
        except ProcessLookupError:
            pass


def _notebook(lab: Lab, path: str) -> dict:
    return lab.api("GET", f"/api/contents/{urllib.parse.quote(path)}?type=notebook&content=1")


def test_every_notebook_opens_as_a_notebook(lab):
    ipynb_before = set((REPO / "notebooks").glob("*.ipynb"))
    listing = lab.api("GET", "/api/contents/notebooks?content=1")
    served = sorted(m["name"] for m in listing["content"] if re.fullmatch(r"\d\d_.*\.py", m["name"]))
    assert served == [p.name for p in NOTEBOOKS]
    for nb in NOTEBOOKS:
        model = _notebook(lab, f"notebooks/{nb.name}")
        assert model["type"] == "notebook" and model["format"] == "json", nb.name
        cells = model["content"]["cells"]
        assert cells and cells[0]["cell_type"] == "markdown" and cells[0]["source"].startswith(f"# {nb.name[:2]} ")
        params = [c for c in cells if "parameters" in c["metadata"].get("tags", [])]
        assert len(params) == 1 and re.search(r'^scale: str = "ci"', params[0]["source"], re.M), nb.name
        assert model["content"]["metadata"]["kernelspec"]["name"] == "python3"
    assert set((REPO / "notebooks").glob("*.ipynb")) == ipynb_before  # opening pairs nothing


def test_saving_writes_the_py_back_unchanged(lab):
    """A notebook saved through the server (as JupyterLab does, with the metadata a kernel adds) is written
    as py:percent only, byte-identical to the committed file (jupytext.toml keeps the header as it is)."""
    model = _notebook(lab, f"notebooks/{CHEAPEST}.py")
    model["content"]["metadata"]["language_info"] = {"name": "python", "version": "3.11.7"}
    folder = f"data/lab-test-{uuid.uuid4().hex[:8]}"  # data/ is git-ignored
    try:
        lab.api("PUT", f"/api/contents/{folder}", {"type": "directory"})
        saved = lab.api("PUT", f"/api/contents/{folder}/{CHEAPEST}.py",
                        {"type": "notebook", "format": "json", "content": model["content"]})
        assert saved["type"] == "notebook"
        written = sorted(p.name for p in (REPO / folder).iterdir())
        assert written == [f"{CHEAPEST}.py"]  # no paired .ipynb
        assert (REPO / folder / f"{CHEAPEST}.py").read_text() == (REPO / "notebooks" / f"{CHEAPEST}.py").read_text()
    finally:
        shutil.rmtree(REPO / folder, ignore_errors=True)


def _run_cells(lab: Lab, kernel_id: str, sources: list[str], timeout: float = 300) -> list[list[dict]]:
    """Execute `sources` one by one on the kernel through the server's websocket; the iopub outputs of each.
    Fails on the first cell that raises."""
    import websocket  # websocket-client, a dependency of jupyter_server

    ws = websocket.create_connection(
        f"{lab.url.replace('http', 'ws', 1)}/api/kernels/{kernel_id}/channels?token={lab.token}", timeout=timeout)
    session, outputs = uuid.uuid4().hex, []
    try:
        for source in sources:
            msg_id = uuid.uuid4().hex
            ws.send(json.dumps({
                "header": {"msg_id": msg_id, "username": "test", "session": session, "msg_type": "execute_request",
                           "version": "5.3"},
                "parent_header": {}, "metadata": {}, "channel": "shell", "buffers": [],
                "content": {"code": source, "silent": False, "store_history": True, "user_expressions": {},
                            "allow_stdin": False, "stop_on_error": True},
            }))
            cell, reply, idle = [], None, False
            while reply is None or not idle:
                msg = json.loads(ws.recv())
                if msg.get("parent_header", {}).get("msg_id") != msg_id:
                    continue
                kind = msg["header"]["msg_type"]
                if msg["channel"] == "shell" and kind == "execute_reply":
                    reply = msg["content"]
                elif msg["channel"] == "iopub" and kind == "status":
                    idle = msg["content"]["execution_state"] == "idle"
                elif msg["channel"] == "iopub" and kind in ("stream", "display_data", "execute_result", "error"):
                    cell.append(msg["content"] | {"output_type": kind})
            assert reply["status"] == "ok", f"{source[:200]}\n{reply.get('ename')}: {reply.get('evalue')}\n" + \
                "\n".join(reply.get("traceback", []))
            outputs.append(cell)
    finally:
        ws.close()
    return outputs


def test_cheapest_notebook_runs_in_a_kernel_of_the_server(lab):
    """notebooks/00 executed cell by cell by a `python3` kernel of the server, with its own default parameters
    (scale="ci"): the kernel is .venv's Python, figures display inline and are saved."""
    model = _notebook(lab, f"notebooks/{CHEAPEST}.py")
    kernel = lab.api("POST", "/api/kernels", {"name": model["content"]["metadata"]["kernelspec"]["name"]})
    try:
        code = [c["source"] for c in model["content"]["cells"] if c["cell_type"] == "code"]
        probe = "import os, sys; print(sys.prefix); print(os.environ['GROWLIB_ROOT'])"
        outputs = _run_cells(lab, kernel["id"], [probe, *code])
    finally:
        lab.api("DELETE", f"/api/kernels/{kernel['id']}")
    prefix, root = outputs[0][0]["text"].split()
    assert Path(prefix) == REPO / ".venv"
    assert Path(root) == lab.root
    shown = [o for cell in outputs for o in cell if o["output_type"] in ("display_data", "execute_result")]
    assert any("image/png" in o["data"] for o in shown), "no figure displayed inline"
    assert any("text/html" in o["data"] for o in shown), "no table displayed"
    figures = lab.root / "data" / "ci" / "figures"
    assert {"fig2_1_rooms.png", "fig2_1_rooms.pdf", "tab_envs.csv", "env_throughput.csv"} <= {
        p.name for p in figures.iterdir()}


@pytest.mark.slow
def test_chromium_renders_notebook_00_in_jupyterlab(lab, tmp_path):
    """Headless chromium opens JupyterLab at notebook 00: the rendered page holds the title cell's text.
    Needs Debian's chromium (`apt-get install -y chromium`); a screenshot goes to tmp_path."""
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium)")
    url = f"{lab.url}/lab/tree/notebooks/{CHEAPEST}.py?token={lab.token}"
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--disable-dev-shm-usage", "--window-size=1400,1000", "--virtual-time-budget=30000"]

    def chrome(*extra: str) -> subprocess.CompletedProcess:
        profile = tmp_path / f"profile-{uuid.uuid4().hex[:6]}"
        return subprocess.run([chromium, *flags, f"--user-data-dir={profile}", *extra, url], capture_output=True,
                              text=True, timeout=180)

    dom = chrome("--dump-dom")
    assert dom.returncode == 0, dom.stderr[-3000:]
    title = next(line for line in (REPO / "notebooks" / f"{CHEAPEST}.py").read_text().splitlines()
                 if line.startswith("# # "))[4:]
    assert "jp-Notebook" in dom.stdout, "JupyterLab did not open the file as a notebook"
    assert title in dom.stdout, f"title {title!r} not on the page"
    shot = tmp_path / "lab_00.png"
    png = chrome(f"--screenshot={shot}")
    assert png.returncode == 0 and shot.stat().st_size > 10_000, png.stderr[-3000:]
