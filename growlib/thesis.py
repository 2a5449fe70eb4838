"""The thesis's headline numbers and claims that this study is compared against, and the equivalence margins by
which they are judged.

:data:`THESIS_REFERENCE` holds the thesis's headline numbers, typed in from PROTOCOL.md's "Headline results" (which
reads them off the thesis's figures and tables). They are REFERENCE values, never results of this study:
:func:`growlib.comparison.comparison` sets this study's estimates beside them, :mod:`growlib.replicate_analysis` the
replications'. Pure data.
"""

from __future__ import annotations

from typing import TypedDict


class ThesisReference(TypedDict):
    """The thesis's headline numbers: incumbent costs by approach (``ant_cost``, ``room_random_cost``), the
    largest relative gain of grown over static of the same size by experiment family (``max_gain``) and the
    range of budget rank correlations by family or experiment (``correlation_range``)."""

    ant_cost: dict[str, float]
    room_random_cost: dict[str, float]
    max_gain: dict[str, float]
    correlation_range: dict[str, tuple[float, float]]


THESIS_REFERENCE: ThesisReference = {
    # PROTOCOL.md, "Headline results to compare against (thesis; cost = -return, lower is better)":
    # "Ant, 100M interactions: grown depth 8 about -1875, grown depth 4 about -1450; static 2/4/8
    #  about -1150/-1105/-1090."  DERIVED: read off the optimisation-process plot, thesis Fig 5.14 (the final HPO
    #  incumbents' costs, approximate); the thesis prints no such numbers and reports no significance test, so any
    #  percentage computed from them (+72% at depth 8, +31.2% at depth 4) is a derived, approximate figure
    "ant_cost": {"grown-d8": -1875.0, "grown-d4": -1450.0, "static-d2": -1150.0, "static-d4": -1105.0,
                 "static-d8": -1090.0},
    # "Room Random 10x10: static depth 1 solves it (-1.0); grown 4 about -0.66, grown 2 about -0.52;
    #  static 2 about +0.22, static 4 about +0.33."  (read off thesis Fig 5.1)
    "room_random_cost": {"static-d1": -1.0, "grown-d4": -0.66, "grown-d2": -0.52, "static-d2": 0.22,
                         "static-d4": 0.33},
    # Not the thesis's: the companion paper (Fehring, Lindauer, Eimer, "Growing with Experience", arXiv 2506.11706,
    # 2025) says grown beats static of the same size by up to 72% on Ant and 48% on MiniHack Room.
    "max_gain": {"deeper-ant": 0.72, "deeper-room": 0.48},
    # "Budget correlations (Net2Deeper) 0.58-0.94; Net2Wider much lower on Room Random (0.10-0.49)."
    #  (thesis Tab A.1, A.2 and A.4a)
    "correlation_range": {"deeper-room": (0.58, 0.94), "wider-room-random": (0.10, 0.49)},
}
"""The thesis's headline numbers (REFERENCE values, quoted from PROTOCOL.md; never results): costs read off its
figures (derived, approximate) and the companion paper's largest gains (``max_gain``, arXiv 2506.11706)."""

MAX_GAIN_SOURCE = "companion paper, arXiv 2506.11706"
"""Where :data:`THESIS_REFERENCE`'s ``max_gain`` is printed (not in the thesis)."""

EQUIVALENCE_MARGINS: dict[str, float] = {
    # Ant's return over a 1,000-step episode: an Ant that stands still earns ~1,000 (healthy reward 1 per step);
    # a tenth of that is the smallest difference read as an effect on locomotion. In forward reward (x velocity
    # summed over the episode's 0.05 s steps, 20 x the metres travelled) 100 is 5 m in 50 s.
    "deeper-ant": 100.0,
    # MiniHack Room's return lies in [-1, 1] (reaching the goal: +1); a tenth of the goal's reward.
    "deeper-room": 0.1,
    "wider-room": 0.1,
    "curriculum": 0.1,
}
"""Family -> the equivalence margin (return units) of every "no drop" / "no difference" / "equivalent"
judgement and the floor below which no ratio is taken (:func:`growlib.verdicts.relative_change`), fixed with its
reason before any number was seen (issue 29)."""

GROWN_DOES_NOT_WIN: dict[tuple[str, str], str] = {
    ("deeper-room-monster", "grown-d4"): "Fig 5.2: growth to 4 does not win",
}
"""(experiment, grown approach) that the thesis finds no better than static of the same size, and where."""

CURRICULUM_BEST = "static-d1-mid"
"""The curriculum approach the thesis finds best at the end of its HPO (Sec 5.2: the depth one baseline, "if
configured to transition between difficulties after 1 Million timesteps, beats all other approaches"; its other
claim there, "all network growth approaches outperform their respective max depth baselines", is a same-size row)."""

WIDER_DOES_NOT_WIN = "Ch. 6: Net2Wider agents 'cannot beat their respective baselines'"
"""The thesis's claim on every Net2Wider approach against the static one of its final size."""

GROWTH_CLAIMS: dict[str, tuple[str, bool]] = {
    # Ch. 6: "when using Net2DeeperNet, knowledge is largely preserved, and there is almost no drop in
    # performance ... with Net2WiderNet, we observed a substantial performance drop following network
    # transformations"
    "deeper-room": ("Net2Deeper keeps performance across growth", True),
    "deeper-ant": ("Net2Deeper keeps performance across growth", True),
    "wider-room": ("Net2Wider drops after growth", False),
}
"""Family -> (the thesis's claim on the return across growth, whether it is "no drop" (True) or "a drop")."""

CORRELATION_TABLES: dict[str, tuple[str, ...]] = {"deeper-room": ("Tab A.1", "Tab A.2"),
                                                  "wider-room-random": ("Tab A.4a",)}
"""The thesis tables (an id, or an id and its part) each ``correlation_range`` is read off."""
