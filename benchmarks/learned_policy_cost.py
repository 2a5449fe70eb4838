"""Why a Room run that learns trains slower: its policy's short episodes, each ended by a NetHack reset.

Loads two finished Room runs' checkpoints (a stage's ``stage_<i>.zip`` under ``data/full/runs/<run key>/``, e.g. one
run that masters the room and one that never learned it, trained with the same configuration) onto the same fresh
training envs (5 x ``Room-Random-10x10``, the train stream, one torch thread) and times, alternating, ``--repeats``
PPO iterations of each (``learn`` of one rollout: SB3's ``collect_rollouts``, then ``PPO.train``); each phase's
fastest iteration counts (the machine is shared). The rollout's share of one NetHack reset is timed beside it
(``--resets`` resets of the same env, the fastest of two rounds).

Printed: per checkpoint the rollout and update seconds, the episodes that ended within the rollout (steps per
episode), its training env steps/s, and as the last line ``ratio X.XXx``: the first checkpoint's training env
steps/s over the second's. What it measures is the policies' behaviour, not code: both checkpoints train on the same
code, and they keep training here (the runs' results are not touched: the loaded models are not saved).

Usage: ``python benchmarks/learned_policy_cost.py RUN_DIR_OR_ZIP RUN_DIR_OR_ZIP [--repeats R] [--resets N]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from growlib.envs import make_env, make_vec_env  # noqa: E402

ROOM = "Room-Random-10x10"
N_ENVS = 5


class _Clock(BaseCallback):
    """The rollout's start and end times and the episodes that end within it."""

    def __init__(self) -> None:
        super().__init__()
        self.start = self.end = 0.0
        self.episodes = 0

    def _on_rollout_start(self) -> None:
        self.start = time.perf_counter()

    def _on_rollout_end(self) -> None:
        self.end = time.perf_counter()

    def _on_step(self) -> bool:
        self.episodes += int(self.locals["dones"].sum())
        return True


def checkpoint(path: str) -> Path:
    """`path` itself if it is a file, else the last ``stage_<i>.zip`` in the folder (one clear error without)."""
    p = Path(path)
    if p.is_file():
        return p
    zips = sorted(p.glob("stage_*.zip"), key=lambda z: int(z.stem.split("_")[1]))
    if not zips:
        raise SystemExit(f"learned_policy_cost: no stage_<i>.zip in {p} (give a run's folder or a checkpoint)")
    return zips[-1]


def reset_seconds(n: int) -> float:
    """The fastest of two rounds of `n` resets of one Room env, per reset."""
    env = make_env(ROOM, "train", 0)
    env.reset(seed=0)
    best = float("inf")
    for _ in range(2):
        t = time.perf_counter()
        for _ in range(n):
            env.reset()
        best = min(best, (time.perf_counter() - t) / n)
    env.close()
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs=2, help="two run folders (data/full/runs/<key>) or stage checkpoints")
    ap.add_argument("--repeats", type=int, default=3, help="iterations per checkpoint, the fastest counted")
    ap.add_argument("--resets", type=int, default=300, help="resets timed on their own")
    args = ap.parse_args()
    torch.set_num_threads(1)
    paths = [checkpoint(r) for r in args.runs]
    models = [PPO.load(str(p), env=make_vec_env(ROOM, N_ENVS, "train", seed=7), device="cpu") for p in paths]
    print(f"load {os.getloadavg()[0]:.2f}; {ROOM}, {N_ENVS} envs, one torch thread; {args.repeats} iterations each")
    best: list[dict[str, float]] = [{} for _ in models]
    for _ in range(args.repeats):
        for model, b in zip(models, best, strict=True):
            clock, n = _Clock(), model.n_steps * model.n_envs
            model.learn(total_timesteps=n, callback=clock, reset_num_timesteps=False)
            update = time.perf_counter() - clock.end
            for k, v in (("rollout", clock.end - clock.start), ("update", update)):
                b[k] = min(b.get(k, float("inf")), v)
            b["episodes"], b["steps"] = clock.episodes, n
    rates = []
    for path, b in zip(paths, best, strict=True):
        rate = b["steps"] / (b["rollout"] + b["update"])
        rates.append(rate)
        print(f"{path}: rollout {b['rollout']:.1f} s ({b['episodes']:.0f} episodes ended in the last, "
              f"{b['steps'] / max(b['episodes'], 1):.1f} steps each), update {b['update']:.1f} s, "
              f"{rate:.0f} training env steps/s")
    print(f"one reset of a {ROOM} env alone: {reset_seconds(args.resets) * 1e3:.2f} ms")
    print(f"ratio {rates[0] / rates[1]:.2f}x")


if __name__ == "__main__":
    main()
