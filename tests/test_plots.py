"""growlib.plots: every figure function returns its Axes (or Figure + axes), draws the expected
artists, and `save` / `table_to_files` write their files."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot; tests only: the library never picks a backend

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from growlib import curves, plots


@pytest.fixture(autouse=True)
def _close_figures() -> Iterator[None]:
    yield
    plt.close("all")


def curve(offset: float = 0.0) -> pd.DataFrame:
    t = np.arange(0, 2_000_000, 25_000)
    mean = np.tanh(t / 1e6) + offset
    return pd.DataFrame({"timestep": t, "mean": mean, "lo": mean - 0.1, "hi": mean + 0.1, "n_seeds": 5})


def trajectory(seed: int) -> pd.DataFrame:
    r = np.random.default_rng(seed)
    trials = pd.DataFrame(
        {"config_id": np.arange(20), "budget": r.integers(1, 3, 20), "cost": r.normal(size=20), "env_steps": 500_000}
    )
    return curves.incumbent_trajectory(trials)


def vertical_lines(ax: Axes, color: str) -> int:
    rgba = matplotlib.colors.to_rgba(color)
    return sum(
        1 for line in ax.lines if np.ptp(line.get_xdata()) == 0 and matplotlib.colors.to_rgba(line.get_color()) == rgba
    )


def test_optimization_process_one_step_line_per_approach() -> None:
    ax = plots.optimization_process({"grown 4": trajectory(0), "static 4": trajectory(1), "static 1": trajectory(2)})
    assert isinstance(ax, Axes)
    assert len(ax.lines) == 3
    assert all(line.get_drawstyle() == "steps-post" for line in ax.lines)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["grown 4", "static 4", "static 1"]
    assert len({line.get_color() for line in ax.lines}) == 3
    assert ax.get_xlabel() and ax.get_ylabel()


def test_optimization_process_draws_on_given_axes() -> None:
    fig, (left, right) = plt.subplots(1, 2)
    assert plots.optimization_process({"a": trajectory(0)}, ax=right) is right
    assert len(left.lines) == 0 and len(right.lines) == 1


def test_training_process_lines_bands_and_markers() -> None:
    curves = {"grown 4": curve(), "static 4": curve(-0.5)}
    ax = plots.training_process(curves, growth_steps=[500_000, 1_000_000, 1_500_000], switch_steps=[1_000_000])
    assert isinstance(ax, Axes)
    assert len(ax.lines) == 2 + 3 + 1  # one mean line per approach, 3 growth lines, 1 switch line
    assert sum(isinstance(c, PolyCollection) for c in ax.collections) == 2  # one CI band per approach
    assert vertical_lines(ax, plots.GROWTH_COLOR) == 3
    assert vertical_lines(ax, plots.SWITCH_COLOR) == 1
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["grown 4 (n=5)", "static 4 (n=5)", "growth", "difficulty switch"]  # each curve with its seeds


def test_training_process_growth_lines_of_several_approaches_are_told_apart() -> None:
    """One approach growing: black lines, one per distinct step; several: each one's lines in its own colour."""
    ax = plots.training_process({"grown-d4": curve(0.2), "static-d4": curve(-0.5)},
                                growth_steps={"grown-d4": [500_000, 1_000_000, 1_000_000], "static-d4": []})
    assert vertical_lines(ax, plots.GROWTH_COLOR) == 2 and len(ax.lines) == 2 + 2
    ax = plots.training_process(
        {"grown-d2": curve(), "grown-d4": curve(0.2), "static-d4": curve(-0.5)},
        growth_steps={"grown-d2": [1_000_000], "grown-d4": [500_000, 1_000_000, 1_500_000], "static-d4": []},
    )
    d2, d4 = (plots.approach_style(a)["color"] for a in ("grown-d2", "grown-d4"))
    assert vertical_lines(ax, plots.GROWTH_COLOR) == 0 and vertical_lines(ax, d2) == 1
    assert vertical_lines(ax, d4) == 3
    assert vertical_lines(ax, plots.SWITCH_COLOR) == 0
    labels = ax.get_legend_handles_labels()[1]
    assert "growth of grown-d2" in labels and "growth of grown-d4" in labels


def test_every_approach_has_one_style_everywhere() -> None:
    """One mapping: the colour is the size, the line style the kind; pairs, controls and curriculum variants differ."""
    style = plots.approach_style
    names = ["grown-d2", "grown-d4", "grown-d8", "static-d1", "static-d2", "static-d4", "static-d8", "mf-static-d4",
             "mf-static-d8", "grown-d4-fixed", "static-d4@grown-d4", "grown-d4@static-d4", "grown-d4-mid",
             "grown-d4-end", "grown-w1024", "static-w4096"]
    styles = {n: (style(n)["color"], str(style(n)["linestyle"])) for n in names}
    assert len(set(styles.values())) == len(names)  # no two approaches alike
    assert style("grown-d8")["color"] == style("static-d8")["color"] != style("grown-d4")["color"]
    assert (style("grown-d8")["linestyle"], style("static-d8")["linestyle"]) == ("-", "--")
    assert style("grown-d8 (setting a)") == style("grown-d8") and style("return") is None
    ax = plots.training_process({"static-d1": curve(), "grown-d4": curve(0.2)})
    other = plots.training_process({"grown-d4": curve(0.2), "static-d2": curve(), "static-d1": curve()})
    first = {line.get_label(): line.get_color() for line in ax.lines}
    second = {line.get_label(): line.get_color() for line in other.lines}
    assert first["static-d1 (n=5)"] == second["static-d1 (n=5)"]  # not by position; each label with its n
    assert first["grown-d4 (n=5)"] == second["grown-d4 (n=5)"]
    assert any(t.get_text().startswith("bands: 95% percentile bootstrap CI over seeds") for t in ax.texts)


def test_correlation_matrix_annotated() -> None:
    m = pd.DataFrame(
        [[1.0, 0.67, np.nan], [0.67, 1.0, 0.91], [np.nan, 0.91, 1.0]],
        index=pd.Index(["1 Layer", "2 Layer", "3 Layer"], name="budget"),
        columns=pd.Index(["1 Layer", "2 Layer", "3 Layer"], name="budget"),
    )
    ax = plots.correlation_matrix(m)
    assert isinstance(ax, Axes)
    texts = sorted(t.get_text() for t in ax.texts)
    assert texts == sorted(["1.00", "0.67", "0.67", "1.00", "0.91", "0.91", "1.00"])  # NaN cells blank
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1 Layer", "2 Layer", "3 Layer"]
    n = pd.DataFrame([[5, 4, 0], [4, 4, 3], [0, 3, 3]], index=m.index, columns=m.columns)
    ax = plots.correlation_matrix(m, counts=n)
    assert sorted(t.get_text() for t in ax.texts) == sorted(  # each cell's n below its value, NaN cells blank
        ["1.00\nn=5", "0.67\nn=4", "0.67\nn=4", "1.00\nn=4", "0.91\nn=3", "0.91\nn=3", "1.00\nn=3"])


def test_weight_heatmaps_shared_scale() -> None:
    r = np.random.default_rng(0)
    weights = [r.normal(size=(512, 512)), np.eye(512), 3.0 * np.eye(64)]
    fig, axes = plots.weight_heatmaps(weights, titles=["Layer 1", "Layer 2", "Layer 3"])
    assert isinstance(fig, Figure)
    panels = list(axes.flat[:3])
    assert all(len(ax.images) == 1 for ax in panels)
    assert all(ax.images[0].get_array().shape == (50, 50) for ax in panels)
    clims = {ax.images[0].get_clim() for ax in panels}
    assert clims == {(0.0, max(3.0, np.abs(weights[0][:50, :50]).max()))}  # one scale: max |W| of all panels
    assert np.all(panels[1].images[0].get_array() >= 0)  # |W|
    assert [ax.get_title() for ax in panels] == ["Layer 1", "Layer 2", "Layer 3"]


def test_morphism_weights_side_by_side() -> None:
    before = np.random.default_rng(1).normal(size=(8, 8))
    after = np.concatenate([before, before], axis=0) / 2  # a widened layer's rows
    fig, axes = plots.morphism_weights(before, after)
    assert isinstance(fig, Figure) and axes.shape == (2,)
    assert axes[0].images[0].get_array().shape == (8, 8)
    assert axes[1].images[0].get_array().shape == (16, 8)
    lo, hi = axes[0].images[0].get_clim()
    assert lo == -hi and axes[1].images[0].get_clim() == (lo, hi)


def test_action_size_vs_return_twin_axes() -> None:
    c = curve()
    df = pd.DataFrame(
        {
            "timestep": c["timestep"],
            "return_mean": c["mean"],
            "return_lo": c["lo"],
            "return_hi": c["hi"],
            "action_size_mean": 1.0 + c["mean"],
            "action_size_lo": 0.9 + c["mean"],
            "action_size_hi": 1.1 + c["mean"],
            "n_seeds": 5,
        }
    )
    ax = plots.action_size_vs_return(df)
    assert isinstance(ax, Axes)
    twins = [other for other in ax.figure.axes if other is not ax]
    assert len(twins) == 1 and len(ax.lines) == 1 and len(twins[0].lines) == 1
    assert len(ax.collections) == 1 and len(twins[0].collections) == 1
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["return", "action size"]


def test_death_share_one_line_per_approach() -> None:
    rows = [(a, t, m, m - 0.1, m + 0.1) for a, m in [("static 2", 0.3), ("static 4", 0.6)] for t in (0, 25_000, 50_000)]
    df = pd.DataFrame(rows, columns=["approach", "timestep", "mean", "lo", "hi"])
    ax = plots.death_share(df)
    assert isinstance(ax, Axes)
    assert len(ax.lines) == 2 and len(ax.collections) == 2
    assert ax.get_ylim() == (0.0, 1.0)


def test_policy_modes_one_point_per_run_and_mode_at_its_share() -> None:
    rows = [("run a", "deterministic", 0.1), ("run a", "uniform", 0.6), ("run b", "deterministic", 0.3),
            ("run b", "uniform", 0.6)]
    df = pd.DataFrame([(lbl, mode, x, x - 0.05, x + 0.05) for lbl, mode, x in rows],
                      columns=["label", "mode", "solved_share", "solved_wilson_lo", "solved_wilson_hi"])
    ax = plots.policy_modes(df)
    points = {c.get_label(): c.lines[0].get_xdata().tolist() for c in ax.containers}
    assert points == {"deterministic": [0.1, 0.3], "uniform": [0.6, 0.6]}, points
    assert [t.get_text() for t in ax.get_yticklabels()] == ["run a", "run b"] and ax.get_xlim() == (0.0, 1.0)
    with pytest.raises(ValueError, match="solved_wilson_hi"):
        plots.policy_modes(df.drop(columns="solved_wilson_hi"))


def test_update_diagnostics_one_panel_per_quantity_one_line_per_run() -> None:
    rows = [(a, seed, t, 2.0 - t / 1e6, 0.1 * seed) for a, seed in [("grown-d4", 0), ("grown-d4", 1), ("static-d4", 0)]
            for t in (10_240, 20_480, 30_720)]
    df = pd.DataFrame(rows, columns=["approach", "seed", "timestep", "entropy", "clip_fraction"])
    fig, axes = plots.update_diagnostics(df, columns=(("entropy", "Entropy"), ("clip_fraction", "Clip fraction")))
    assert len(axes) == 2 and all(len(ax.lines) == 3 for ax in axes)
    assert [line.get_label() for line in axes[1].lines] == ["grown-d4 seed 0", "grown-d4 seed 1", "static-d4 seed 0"]
    assert axes[1].lines[1].get_ydata().tolist() == [0.1, 0.1, 0.1]
    first, second, static = axes[0].lines
    assert first.get_linestyle() == second.get_linestyle() != static.get_linestyle()  # the arm's style (colour: size)
    assert second.get_alpha() < first.get_alpha()  # an arm's later seed fainter
    with pytest.raises(ValueError, match="approx_kl"):
        plots.update_diagnostics(df)  # the default panels need approx_kl


def test_save_writes_png_and_pdf_with_one_stamp(tmp_path: Path) -> None:
    ax = plots.training_process({"grown": curve()}, growth_steps=[1_000_000])
    target = tmp_path / "sub" / "fig_5_3"
    paths = plots.save(ax, target, scale="ci")
    assert paths == [tmp_path / "sub" / "fig_5_3.png", tmp_path / "sub" / "fig_5_3.pdf"]
    assert all(p.stat().st_size > 0 for p in paths)
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and paths[1].read_bytes()[:5] == b"%PDF-"
    plots.save(ax.figure, target, scale="small")  # a second save replaces the stamp
    stamps = [t.get_text() for t in ax.figure.texts]
    assert stamps == ["scale=small"]
    with pytest.raises(ValueError, match="scale"):
        plots.save(ax, target, scale="huge")


def test_table_to_files(tmp_path: Path) -> None:
    m = pd.DataFrame([[1.0, 0.72], [0.72, 1.0]], index=["1 Layer", "2 Layer"], columns=["1 Layer", "2 Layer"])
    csv, tex = plots.table_to_files(m, tmp_path / "tab_a_1b", caption="Budget correlation, Net2Deeper depth 2")
    assert csv.suffix == ".csv" and tex.suffix == ".tex"
    pd.testing.assert_frame_equal(pd.read_csv(csv, index_col=0), m)
    latex = tex.read_text()
    assert "0.72" in latex and r"\caption{Budget correlation, Net2Deeper depth 2}" in latex
    assert r"\begin{tabular}" in latex
    fallback = plots._latex_tabular(m, "cap", ".2f")
    assert r"\begin{tabular}{lrr}" in fallback and "1 Layer & 1.00 & 0.72" in fallback
    # a table of rows: its 0..n-1 index is not written (the csv reads back with no "Unnamed: 0" column)
    rows = pd.DataFrame({"pair": ["grown-d8 vs static-d8", "grown-d4 vs static-d4"], "improvement_pct": [-9.2, 67.9]})
    csv, tex = plots.table_to_files(rows, tmp_path / "tab_rows", caption="Rows")
    pd.testing.assert_frame_equal(pd.read_csv(csv), rows)
    assert r"\begin{tabular}{lr}" in tex.read_text() and "0 & grown" not in tex.read_text()
    fallback = plots._latex_tabular(rows, "cap", ".1f", index=False)
    assert r"\begin{tabular}{rr}" in fallback and "grown-d4 vs static-d4 & 67.9" in fallback


def test_return_vs_flops_and_dormancy_labels():
    from growlib import plots

    curve = pd.DataFrame({"flops": [0.0, 1e9, 2e9], "mean": [0.0, 0.5, 1.0], "lo": [0.0, 0.4, 0.9],
                          "hi": [0.0, 0.6, 1.0]})
    ax = plots.return_vs_flops({"grown": curve, "static": curve.assign(mean=curve["mean"] / 2)})
    assert len(ax.lines) == 2 and len(ax.collections) == 2 and "FLOPs" in ax.get_xlabel()
    dorm = curve.rename(columns={"flops": "timestep"})
    ax = plots.training_process({"grown": dorm}, growth_steps=[1e9], ylabel="Dormant units (share)")
    assert ax.get_ylabel() == "Dormant units (share)" and len(ax.lines) == 2
    with pytest.raises(ValueError, match="needs columns"):
        plots.return_vs_flops({"x": dorm})


def test_run_successes_one_panel_per_run_its_share_and_growth() -> None:
    rows = [("grown-d4", 0, t, r) for t, r in ((0, 1), (10, 5), (20, 10))] + [
        ("grown-d4", 3, t, r) for t, r in ((0, 0), (10, 0), (20, 2))] + [("static-d4", 1, t, 10) for t in (0, 10, 20)]
    df = pd.DataFrame(rows, columns=["approach", "seed", "timestep", "reached"]).assign(episodes=10)
    fig, axes = plots.run_successes(df, {"grown-d4": [10], "static-d4": []}, {("grown-d4", 3): "held-out: 2 of 10"})
    assert axes.shape == (2, 2) and not axes[1, 1].get_visible()  # static-d4 has one seed: its second cell hidden
    grown0, grown3, static1 = axes[0, 0], axes[0, 1], axes[1, 0]
    assert grown0.lines[0].get_ydata().tolist() == [0.1, 0.5, 1.0]
    assert grown3.lines[0].get_ydata().tolist() == [0.0, 0.0, 0.2]
    assert [line.get_xdata()[0] for line in grown0.lines[1:]] == [10]  # one growth line
    assert len(static1.lines) == 1 and static1.lines[0].get_ydata().tolist() == [1.0, 1.0, 1.0]  # no growth
    assert grown3.get_title() == "grown-d4 seed 3\nheld-out: 2 of 10" and static1.get_title() == "static-d4 seed 1"
    assert grown0.lines[0].get_linestyle() != static1.lines[0].get_linestyle()  # the arm's style
    with pytest.raises(ValueError, match="episodes"):
        plots.run_successes(df.drop(columns="episodes"))
    with pytest.raises(ValueError, match="at least one run"):
        plots.run_successes(df.iloc[:0])
