"""One function per figure kind of the thesis; each draws on an Axes and returns it.

Single-panel functions take ``ax: Axes | None = None`` (a new figure when None) and return the
Axes they drew on. The two multi-panel ones (:func:`weight_heatmaps`, :func:`morphism_weights`)
return ``(Figure, ndarray of Axes)`` like ``plt.subplots``. They draw the tidy tables of
:mod:`growlib.stats`; none computes statistics itself. :func:`save` writes PNG + PDF with the
scale stamped in a corner, :func:`table_to_files` writes a table as CSV + LaTeX.

No backend is chosen here (notebooks keep their inline backend; tests select "Agg"), and no
global style is set. Every approach has one colour and line style in every figure (:func:`approach_style`, the
one mapping): the colour says its network's size (depth or width, from seaborn's colourblind-safe "colorblind"
palette), the line style its kind (grown solid, static dashed, multi-fidelity static dotted, a fixed-configuration
ablation dash-dot, a control arm ``<approach>@<donor>`` dash-dot-dot when grown, long dashes when static); the
curriculum's approaches the same hue, lighter for a switch in the middle (``-mid``), darker at the end
(``-end``). Curves that are no approach (``return``, ``action size``) take the palette in order.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter, PercentFormatter

from growlib.paths import check_scale

GROWTH_COLOR = "black"  # thesis: a black vertical line at each growth
SWITCH_COLOR = "tab:red"  # thesis: a red vertical line at a difficulty switch
BAND_ALPHA = 0.25
_STAMP_GID = "growlib-scale-stamp"


def palette(n: int) -> list[tuple[float, float, float]]:
    """`n` colours of seaborn's colourblind-safe palette (cycled beyond its 10 colours)."""
    base = sns.color_palette("colorblind")
    return [base[i % len(base)] for i in range(n)]


_SIZE_COLOUR = {"d1": 2, "d2": 0, "d4": 1, "d8": 4, "w1024": 6, "w4096": 5}
"""Network size -> index into the colourblind palette (green, blue, orange, purple, pink, brown: no two alike)."""
_KIND_STYLE = {"grown": "-", "static": "--", "mf-static": ":"}
_APPROACH = re.compile(r"(?<![\w-])(mf-static|static|grown)-(d\d+|w\d+)(-fixed|-mid|-end)?(@[\w-]+)?")


def approach_style(label: str) -> dict[str, object] | None:
    """The colour and line style (``color``, ``linestyle``) of the approach that `label` names (``grown-d8``,
    ``static-d4@grown-d4``, ``grown-d4-mid``, or a label containing one, e.g. ``grown-d8 (a)``); None when it names
    no approach. The same approach gets the same style in every figure (see the module docstring)."""
    m = _APPROACH.search(label)
    if m is None:
        return None
    kind, size, variant, donor = m.groups()
    colour = np.array(sns.color_palette("colorblind")[_SIZE_COLOUR.get(size, 7)])
    if variant == "-mid":  # the curriculum's switch in the middle: the same hue, lighter; at the end: darker
        colour = colour + (1.0 - colour) * 0.35
    elif variant == "-end":
        colour = colour * 0.6
    linestyle: object = "-." if variant == "-fixed" else _KIND_STYLE[kind]
    if donor:  # trained with another approach's hyperparameters: grown dash-dot-dot, static long dashes
        linestyle = (0, (6, 2, 1, 2, 1, 2)) if kind == "grown" else (0, (9, 3))
    return {"color": tuple(float(c) for c in colour), "linestyle": linestyle}


def _styles(labels: Sequence[str]) -> list[dict[str, object]]:
    """One style per label: the approach's (:func:`approach_style`), else the palette's next colour, solid."""
    rest = iter(palette(len(labels)))
    return [approach_style(str(label)) or {"color": next(rest), "linestyle": "-"} for label in labels]


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.0, 3.8)) -> Axes:
    if ax is None:
        _, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax


def _style(ax: Axes, xlabel: str, ylabel: str, x_engineering: bool = True) -> None:
    """Labels, a light grid, no top/right spines; engineering ticks (1M, 500k) on the x-axis."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if x_engineering:
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.grid(True, alpha=0.3, linewidth=0.6)
    ax.spines[["top", "right"]].set_visible(False)


def _require(df: pd.DataFrame, columns: Sequence[str], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{what} needs columns {list(columns)}; missing {missing} (has {list(df.columns)})")


def _band(ax: Axes, df: pd.DataFrame, prefix: str, color: object, label: str | None, x: str = "timestep",
          linestyle: object = "-") -> None:
    """Mean line plus a CI band from columns ``{prefix}mean, {prefix}lo, {prefix}hi`` over column `x`."""
    ax.fill_between(df[x], df[f"{prefix}lo"], df[f"{prefix}hi"], color=color, alpha=BAND_ALPHA, linewidth=0)
    ax.plot(df[x], df[f"{prefix}mean"], color=color, label=label, linewidth=1.6, linestyle=linestyle)


def optimization_process(curves: Mapping[str, pd.DataFrame], ax: Axes | None = None) -> Axes:
    """Incumbent cost against environment interactions, one step line per approach (Fig 5.1).

    `curves` maps an approach's label to :func:`growlib.curves.incumbent_trajectory` output
    (columns ``env_interactions, incumbent_cost``). One Line2D per approach, ``drawstyle
    steps-post``; the NaN prefix before the first highest-budget result is left blank.
    """
    ax = _axes(ax)
    for (name, df), style in zip(curves.items(), _styles(list(curves)), strict=True):
        _require(df, ["env_interactions", "incumbent_cost"], "optimization_process")
        ax.step(df["env_interactions"], df["incumbent_cost"], where="post", label=name, linewidth=1.6, **style)
    _style(ax, "Environment interactions", "Incumbent cost (−mean return)")
    ax.legend(frameon=False)
    return ax


def _vlines(ax: Axes, steps: Sequence[float], color: str, label: str, linestyle: str) -> None:
    """One vertical line per distinct step, the first one labelled for the legend."""
    for i, step in enumerate(sorted(set(float(s) for s in steps))):
        ax.axvline(step, color=color, linestyle=linestyle, linewidth=1.0, label=label if i == 0 else None, zorder=1)


def training_process(
    curves: Mapping[str, pd.DataFrame],
    growth_steps: Mapping[str, Sequence[int]] | Sequence[int] = (),
    switch_steps: Sequence[int] = (),
    ax: Axes | None = None,
    ylabel: str = "Return (mean over seeds of IQM)",
    band: str = "bands: 95% percentile bootstrap CI over seeds; n: seeds",
) -> Axes:
    """Incumbent training process: mean return with its 95% CI band per approach (Fig 5.3); with
    another `ylabel`, any per-timestep curve of that shape (e.g. the share of dormant units). Each approach's
    legend entry carries its number of seeds (``n_seeds``, where the curve has it) and `band` says below the x label
    what the bands are ("" for nothing).

    `curves` maps an approach's label to :func:`growlib.curves.training_curve` output (columns
    ``timestep, mean, lo, hi``). A black vertical line marks each growth, a red dashed one each
    difficulty switch (curriculum). `growth_steps` is a list of timesteps or a mapping approach ->
    timesteps (e.g. ``{"grown 4": [...], "static 4": []}``); either way one line is drawn per
    distinct timestep. Artists: per approach one Line2D (``ax.lines``) and one band
    (``ax.collections``), then one Line2D per growth and per switch timestep.
    """
    ax = _axes(ax)
    for (name, df), style in zip(curves.items(), _styles(list(curves)), strict=True):
        _require(df, ["timestep", "mean", "lo", "hi"], "training_process")
        label = f"{name} (n={int(df['n_seeds'].max())})" if "n_seeds" in df.columns and len(df) else name
        _band(ax, df, "", style["color"], label, linestyle=style["linestyle"])
    if curves and band:
        ax.text(0.0, -0.2, band, transform=ax.transAxes, fontsize=7, color="0.35", va="top")  # below the x label
    growing = {name: list(steps) for name, steps in growth_steps.items() if len(steps)} if isinstance(
        growth_steps, Mapping) else {"": list(growth_steps)}
    if len(growing) > 1:  # several approaches grow at different steps: each one's lines in its own colour
        for name, steps in growing.items():
            style = approach_style(name)
            _vlines(ax, steps, style["color"] if style else GROWTH_COLOR, f"growth of {name}", ":")
    else:
        _vlines(ax, [s for steps in growing.values() for s in steps], GROWTH_COLOR, "growth", "-")
    _vlines(ax, list(switch_steps), SWITCH_COLOR, "difficulty switch", "--")
    _style(ax, "Environment interactions (timesteps)", ylabel)
    ax.legend(frameon=False)
    return ax


def return_vs_flops(curves: Mapping[str, pd.DataFrame], ax: Axes | None = None) -> Axes:
    """Return against cumulative training FLOPs, mean with its 95% CI band per approach.

    `curves` maps an approach's label to :func:`growlib.ablations.flops_curves` output (columns
    ``flops, mean, lo, hi``). Artists: per approach one Line2D and one band.
    """
    ax = _axes(ax)
    for (name, df), style in zip(curves.items(), _styles(list(curves)), strict=True):
        _require(df, ["flops", "mean", "lo", "hi"], "return_vs_flops")
        _band(ax, df, "", style["color"], name, x="flops", linestyle=style["linestyle"])
    _style(ax, "Training FLOPs (counted matmuls, rollouts + updates)", "Return (mean over seeds of IQM)")
    ax.legend(frameon=False)
    return ax


def correlation_matrix(matrix: pd.DataFrame, ax: Axes | None = None, label: str = "Spearman ρ",
                       counts: pd.DataFrame | None = None) -> Axes:
    """Annotated heatmap of a budget rank-correlation matrix (Tab A.1 as a figure).

    `matrix` is :func:`growlib.stats.budget_correlation` output (square, index and columns the
    budgets; rename them first for labels such as "1 Layer"). Values are printed with 2 decimals,
    with each cell's n below them where `counts` (same shape: :func:`growlib.stats.budget_common_counts`) is given;
    NaN cells are left blank. The colour scale is fixed to [-1, 1] (diverging, colourblind-safe).
    """
    ax = _axes(ax, figsize=(1.1 * len(matrix) + 2.0, 1.0 * len(matrix) + 1.0))
    values = matrix.astype(float)
    annot: Any = True
    if counts is not None:
        annot = np.array([[f"{v:.2f}\nn={int(n)}" if np.isfinite(v) else "" for v, n in zip(row, nrow, strict=True)]
                          for row, nrow in zip(values.to_numpy(), counts.to_numpy(), strict=True)])
    sns.heatmap(
        values,
        annot=annot,
        fmt=".2f" if counts is None else "",
        vmin=-1.0,
        vmax=1.0,
        cmap="vlag",
        square=True,
        linewidths=0.5,
        cbar_kws={"label": label},
        ax=ax,
    )
    ax.set_xlabel(str(matrix.columns.name or "budget").capitalize())
    ax.set_ylabel(str(matrix.index.name or "budget").capitalize())
    ax.tick_params(axis="y", rotation=0)
    return ax


def _latex_tabular(df: pd.DataFrame, caption: str, float_format: str, index: bool = True) -> str:
    """A minimal LaTeX table (its first column the index, when `index`), used only when pandas' Styler (jinja2)
    is unavailable."""

    def cell(v: object) -> str:
        text = format(v, float_format) if isinstance(v, float | np.floating) else str(v)
        return text.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")

    first = [[cell(df.index.name or "")], *([cell(i)] for i in df.index)] if index else [[]] * (len(df) + 1)
    header = " & ".join(first[0] + [cell(c) for c in df.columns]) + r" \\"
    body = [" & ".join(f + [cell(v) for v in row]) + r" \\" for f, row in zip(first[1:], df.to_numpy(), strict=True)]
    align = "l" * index + "r" * df.shape[1]
    return "\n".join(
        [r"\begin{table}", r"\centering", rf"\caption{{{caption}}}", r"\begin{tabular}{" + align + "}",
         r"\toprule", header, r"\midrule", *body, r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    )  # fmt: skip


def table_to_files(df: pd.DataFrame, path: str | Path, caption: str, float_format: str = ".2f") -> list[Path]:
    """Write `df` as ``path.csv`` and ``path.tex`` (booktabs table with `caption`), its index included unless it
    is the default 0..n-1 (a table of rows, whose numbers mean nothing).

    `path` has no suffix. Floats are written with `float_format` in LaTeX and at full precision in
    the CSV. Uses ``DataFrame.to_latex`` (needs jinja2); without jinja2 a small tabular writer.
    Returns the two paths.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    csv, tex = path.with_name(path.name + ".csv"), path.with_name(path.name + ".tex")
    index = df.index.name is not None or not df.index.equals(pd.RangeIndex(len(df)))
    df.to_csv(csv, index=index)
    try:
        import jinja2  # noqa: F401  (pandas' to_latex renders through jinja2)

        latex = df.to_latex(caption=caption, float_format=lambda v: format(v, float_format), na_rep="--",
                            index=index)
    except ImportError:
        latex = _latex_tabular(df, caption, float_format, index)
    tex.write_text(latex)
    return [csv, tex]


def _panel_grid(n: int, panel: float = 2.6) -> tuple[Figure, np.ndarray]:
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(panel * cols + 0.8, panel * rows), layout="constrained", squeeze=False
    )
    for extra in axes.flat[n:]:
        extra.set_visible(False)
    return fig, axes


def weight_heatmaps(
    weights: Sequence[np.ndarray], titles: Sequence[str] | None = None, block: int = 50
) -> tuple[Figure, np.ndarray]:
    """|W| of the top-left `block` x `block` corner of every extractor layer, shared colour scale (Fig 5.6).

    `weights` are the layers' weight matrices in order, each ``(out_features, in_features)`` as in
    ``torch.nn.Linear.weight`` (convert with ``.detach().cpu().numpy()``); `titles` default to
    "Layer 1", ... One panel per layer (at most 4 per row), one shared colourbar whose range is
    ``[0, max |W| over all panels]``. Returns ``(Figure, axes)`` with ``axes`` the 2-D array of
    panels (unused cells hidden); panel i is ``axes.flat[i]`` and holds one image.
    """
    if not weights:
        raise ValueError("weight_heatmaps needs at least one weight matrix")
    titles = [f"Layer {i + 1}" for i in range(len(weights))] if titles is None else list(titles)
    if len(titles) != len(weights):
        raise ValueError(f"{len(weights)} weight matrices but {len(titles)} titles")
    blocks = [np.abs(np.asarray(w, dtype=float)[:block, :block]) for w in weights]
    vmax = max(float(b.max()) for b in blocks) or 1.0
    fig, axes = _panel_grid(len(blocks))
    for ax, b, title in zip(axes.flat, blocks, titles, strict=False):  # hidden cells beyond the panels
        image = ax.imshow(b, cmap="viridis", vmin=0.0, vmax=vmax, interpolation="nearest")
        ax.set_title(title)
        ax.set_xlabel("input unit")
        ax.set_ylabel("output unit")
    fig.colorbar(image, ax=axes.ravel().tolist(), label="|weight|", shrink=0.9)
    return fig, axes


def morphism_weights(
    before: np.ndarray, after: np.ndarray, titles: tuple[str, str] = ("before growth", "after growth")
) -> tuple[Figure, np.ndarray]:
    """A weight matrix before and after a morphism, side by side (analogue of thesis Fig 3.2/3.3).

    Signed values on one diverging colour scale symmetric around 0 (shared by both panels), so that
    an identity layer (Net2DeeperNet) or split units (Net2WiderNet, where `after` is larger) are
    visible. Matrices are ``(out_features, in_features)``. Returns ``(Figure, axes)`` with ``axes``
    of shape (2,).
    """
    mats = [np.asarray(before, dtype=float), np.asarray(after, dtype=float)]
    if any(m.ndim != 2 for m in mats):
        raise ValueError("morphism_weights needs two 2-D weight matrices")
    vmax = max(float(np.abs(m).max()) for m in mats) or 1.0
    fig, axes = plt.subplots(1, 2, figsize=(7.5, 3.4), layout="constrained")
    for ax, m, title in zip(axes, mats, titles, strict=True):
        image = ax.imshow(m, cmap="vlag", vmin=-vmax, vmax=vmax, interpolation="nearest")
        ax.set_title(f"{title} {m.shape[0]}×{m.shape[1]}")
        ax.set_xlabel("input unit")
        ax.set_ylabel("output unit")
    fig.colorbar(image, ax=list(axes), label="weight", shrink=0.9)
    return fig, axes


def action_size_vs_return(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Return (left axis) and mean action size (right, twin axis) over training (Fig 5.17).

    `df` is :func:`growlib.curves.action_size_vs_return` output. Each quantity is a line with its
    CI band; the left Axes is returned and holds the return line, its twin (``ax.figure.axes``,
    sharing the x-axis) the action-size line; one legend lists both.
    """
    _require(df, ["timestep", "return_mean", "return_lo", "return_hi", "action_size_mean"], "action_size_vs_return")
    ax = _axes(ax)
    c_ret, c_size = palette(2)
    _band(ax, df, "return_", c_ret, "return")
    twin = ax.twinx()
    _band(twin, df, "action_size_", c_size, "action size")
    _style(ax, "Environment interactions (timesteps)", "Return (mean over seeds of IQM)")
    twin.set_ylabel("Mean squared action norm per step")  # what the store holds (Ant's control cost, / 0.5)
    twin.spines[["top"]].set_visible(False)
    handles = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    ax.legend(handles=handles, frameon=False, loc="best")
    return ax


def death_share(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Share of evaluation episodes ending in death over training, per approach (Fig A.2).

    `df` is :func:`growlib.curves.share_by_status` output (columns ``approach, timestep, mean, lo,
    hi``; shares in 0..1, shown in percent). One line and one CI band per approach, in the order
    the approaches first appear.
    """
    _require(df, ["approach", "timestep", "mean", "lo", "hi"], "death_share")
    ax = _axes(ax)
    approaches = list(dict.fromkeys(df["approach"]))
    for name, style in zip(approaches, _styles([str(a) for a in approaches]), strict=True):
        _band(ax, df[df["approach"] == name].sort_values("timestep"), "", style["color"], str(name),
              linestyle=style["linestyle"])
    _style(ax, "Environment interactions (timesteps)", "Evaluation episodes ending in death")
    ax.yaxis.set_major_formatter(PercentFormatter(xmax=1.0))
    ax.set_ylim(0.0, 1.0)
    ax.legend(frameon=False)
    return ax


def policy_modes(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Share of held-out levels solved by each run's final policy, per way of playing it, with its interval.

    `df` is :func:`growlib.probes.table` output (columns ``label, mode, solved_share, solved_wilson_lo,
    solved_wilson_hi``; shares in 0..1, shown in percent): one row of points per run, one marker per mode (in the
    order the modes first appear), horizontal bars for the intervals.
    """
    _require(df, ["label", "mode", "solved_share", "solved_wilson_lo", "solved_wilson_hi"], "policy_modes")
    labels, modes = list(dict.fromkeys(df["label"])), list(dict.fromkeys(df["mode"]))
    ax = _axes(ax, figsize=(6.0, 1.0 + 0.55 * len(labels) * len(modes) / 2))
    for j, (mode, color) in enumerate(zip(modes, palette(len(modes)), strict=True)):
        rows = df[df["mode"] == mode].set_index("label").reindex(labels)
        y = np.arange(len(labels)) + (j - (len(modes) - 1) / 2) * 0.22
        share = rows["solved_share"].to_numpy(float)
        err = [share - rows["solved_wilson_lo"].to_numpy(float), rows["solved_wilson_hi"].to_numpy(float) - share]
        ax.errorbar(share, y, xerr=err, fmt="o", color=color, label=str(mode), capsize=2, markersize=4)
    ax.set_yticks(np.arange(len(labels)), labels)
    ax.invert_yaxis()
    _style(ax, "Held-out levels solved", "", x_engineering=False)
    ax.xaxis.set_major_formatter(PercentFormatter(xmax=1.0))
    ax.set_xlim(0.0, 1.0)
    ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return ax


def update_diagnostics(df: pd.DataFrame, columns: Sequence[tuple[str, str]] = (
        ("entropy", "Policy entropy (nats)"), ("clip_fraction", "Clip fraction"), ("approx_kl", "Approx. KL")),
        ) -> tuple[Figure, np.ndarray]:
    """What SB3 logged of each PPO update over training, one panel per quantity of `columns` (column, label), one
    line per run, its approach's colour and line style.

    `df` is :func:`growlib.archive.shipped_updates` output with an ``entropy`` column added (minus SB3's
    ``entropy_loss``): columns ``approach, seed, timestep`` and those of `columns`.
    """
    _require(df, ["approach", "seed", "timestep", *[c for c, _ in columns]], "update_diagnostics")
    fig, axes = plt.subplots(1, len(columns), figsize=(3.6 * len(columns), 3.0), layout="constrained", squeeze=False)
    runs = list(dict.fromkeys(zip(df["approach"].astype(str), df["seed"], strict=True)))
    approaches = list(dict.fromkeys(a for a, _ in runs))
    styles = dict(zip(approaches, _styles(approaches), strict=True))
    for ax, (column, label) in zip(axes[0], columns, strict=True):
        for approach, seed in runs:
            rows = df[(df["approach"] == approach) & (df["seed"] == seed)].sort_values("timestep")
            nth = [s for a, s in runs if a == approach].index(seed)  # an arm's seeds: its style, fainter
            ax.plot(rows["timestep"], rows[column], label=f"{approach} seed {seed}", linewidth=1.0,
                    alpha=0.9 ** (2 * nth), **styles[approach])
        _style(ax, "Environment interactions (timesteps)", label)
    axes[0, -1].legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    return fig, axes[0]


def run_successes(df: pd.DataFrame, growth_steps: Mapping[str, Sequence[int]] | None = None,
                  notes: Mapping[tuple[str, int], str] | None = None, panel: tuple[float, float] = (2.3, 1.5),
                  ) -> tuple[Figure, np.ndarray]:
    """Each run's share of periodic evaluation episodes that reach the goal over training, one panel per run: a row
    per approach (in order of appearance), a column per seed (in order), in the approach's style, with a black line
    at each of the approach's growths (`growth_steps`: approach -> timesteps) and `notes` ((approach, seed) -> text,
    e.g. its held-out levels solved) in the panel's title. What single runs did, so no band: where a mean over seeds
    hides that one seed learned and another lost what it learned, these panels show it.

    `df` is :func:`growlib.replicate_analysis.run_successes` output (columns ``approach, seed, timestep, reached,
    episodes``). Returns ``(Figure, axes)``, ``axes[row, column]``; a cell whose approach has fewer seeds is hidden.
    Artists per drawn panel: one Line2D of the share (``ax.lines[0]``), one filled area, one Line2D per growth."""
    _require(df, ["approach", "seed", "timestep", "reached", "episodes"], "run_successes")
    if df.empty:
        raise ValueError("run_successes needs at least one run's periodic evaluations")
    approaches = list(dict.fromkeys(df["approach"].astype(str)))
    seeds = {a: sorted(df.loc[df["approach"] == a, "seed"].unique()) for a in approaches}
    cols = max(len(s) for s in seeds.values())
    fig, axes = plt.subplots(len(approaches), cols, figsize=(panel[0] * cols + 0.6, panel[1] * len(approaches) + 0.6),
                             layout="constrained", squeeze=False, sharex=True, sharey=True)
    styles = dict(zip(approaches, _styles(approaches), strict=True))
    for row, approach in enumerate(approaches):
        for col in range(cols):
            ax = axes[row, col]
            if col >= len(seeds[approach]):
                ax.set_visible(False)
                continue
            seed = seeds[approach][col]
            run = df[(df["approach"] == approach) & (df["seed"] == seed)].sort_values("timestep")
            share = run["reached"] / run["episodes"]
            color = styles[approach]["color"]
            ax.plot(run["timestep"], share, linewidth=1.0, drawstyle="steps-mid", **styles[approach])
            ax.fill_between(run["timestep"], share, step="mid", color=color, alpha=BAND_ALPHA, linewidth=0)
            _vlines(ax, list((growth_steps or {}).get(approach, ())), GROWTH_COLOR, "growth", "-")
            note = (notes or {}).get((approach, int(seed)))
            ax.set_title(f"{approach} seed {seed}" + (f"\n{note}" if note else ""), fontsize=7)
            ax.set_ylim(0.0, 1.02)
            ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
            ax.xaxis.set_major_formatter(EngFormatter())
            ax.tick_params(labelsize=6)
    fig.supxlabel("Environment interactions (timesteps)", fontsize=8)
    fig.supylabel("Periodic episodes reaching the goal", fontsize=8)
    return fig, axes


def save(fig_or_ax: Figure | Axes, path: str | Path, scale: str, dpi: int = 200) -> list[Path]:
    """Write the figure as ``path.png`` and ``path.pdf`` with a small "scale=<scale>" stamp.

    `path` has no suffix; its folder is created. The stamp sits in the bottom-right corner in grey
    (saving again replaces it rather than adding another). `scale` must be one of
    :data:`growlib.paths.SCALES`. Returns the two paths.
    """
    fig = fig_or_ax if isinstance(fig_or_ax, Figure) else fig_or_ax.get_figure(root=True)
    if not isinstance(fig, Figure):
        raise ValueError("save needs a Figure or an Axes that belongs to one")
    for text in [t for t in fig.texts if t.get_gid() == _STAMP_GID]:
        text.remove()
    fig.text(0.995, 0.005, f"scale={check_scale(scale)}", ha="right", va="bottom", fontsize=6, color="0.5",
             gid=_STAMP_GID)  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = [path.with_name(path.name + suffix) for suffix in (".png", ".pdf")]
    title = figure_title(fig)
    for target in out:  # the title travels in the file (PNG tEXt / PDF info): growlib.site captions it from there
        fig.savefig(target, dpi=dpi, bbox_inches="tight", metadata={"Title": title} if title else None)
    return out


def figure_title(fig: Figure) -> str:
    """What a figure says it shows: its suptitle, else its Axes' titles (left, centre, right) joined by " | ", with
    line breaks as spaces; empty when it has none."""
    sup = fig.get_suptitle()
    titles = [sup] if sup else [t for ax in fig.axes for loc in ("left", "center", "right")
                                if (t := ax.get_title(loc=loc))]
    return " | ".join(" ".join(t.split()) for t in dict.fromkeys(titles))
