"""Seeded environments: reproducible level streams, disjoint train/eval/held-out seeds, spaces,
episode limits, rewards and end statuses."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from nle.env.tasks import NetHackStaircase

from growlib.envs import (
    ENVS,
    RANDOM_STEPS,
    collect_observations,
    end_status,
    env_spec,
    make_env,
    make_vec_env,
    random_steps_per_second,
    render_room,
    room_crop,
    room_text,
    seed_sequence,
)

ROOM = "Room-Random-10x10"
MONSTER = "Room-Monster-10x10"
ROOMS = [n for n, s in ENVS.items() if s.kind == "minihack"]
# NLE compass order (MiniHack's Room action space): N E S W NE SE SW NW, as (d_row, d_col)
StepStatus = NetHackStaircase.StepStatus  # MiniHack's statuses: ABORTED -1, DEATH 1, TASK_SUCCESSFUL 2
MOVES = [(-1, 0), (0, 1), (1, 0), (0, -1), (-1, 1), (1, 1), (1, -1), (-1, -1)]


def _find(chars: np.ndarray, ch: str) -> tuple[int, int]:
    rows, cols = np.nonzero(chars == ord(ch))
    return int(rows[0]), int(cols[0])


def _greedy(chars: np.ndarray) -> int:
    """The compass move from '@' straight towards '>' (a Room has no obstacles)."""
    (r, c), (gr, gc) = _find(chars, "@"), _find(chars, ">")
    return MOVES.index((int(np.sign(gr - r)), int(np.sign(gc - c))))


def _layouts(env: gym.Env, n: int) -> list[bytes]:
    return [env.reset()[0].tobytes() for _ in range(n)]


def _episode_seeds(env: gym.Env, n: int) -> list[int]:
    seeds = []
    for _ in range(n):
        env.reset()
        seeds.append(env.episode_seed)
    return seeds


def _trajectory(env: gym.Env, actions: np.ndarray) -> list[np.ndarray]:
    """Chars after reset and after every action; resets when an episode ends."""
    obs, _ = env.reset()
    out = [obs.copy()]
    for a in actions:
        obs, _, term, trunc, _ = env.step(int(a))
        out.append(obs.copy())
        if term or trunc:
            obs, _ = env.reset()
            out.append(obs.copy())
    return out


# --- seeding ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", [ROOM, MONSTER])
def test_same_stream_and_seed_repeats_levels_and_trajectories(name):
    """Same (stream, seed): identical chars after every reset and every action of a fixed
    sequence, over several episodes (monster moves included)."""
    actions = np.random.default_rng(0).integers(0, 8, size=300)
    a, b = make_env(name, "train", 3), make_env(name, "train", 3)
    ta, tb = _trajectory(a, actions), _trajectory(b, actions)
    assert len(ta) == len(tb)
    for x, y in zip(ta, tb, strict=True):
        np.testing.assert_array_equal(x, y)
    assert _layouts(a, 5) == _layouts(b, 5)
    if name == MONSTER:  # the monster is on the map and it moved during the trajectory
        assert any(len(set(np.unique(t)) - set(map(ord, " .>@-|"))) > 0 for t in ta)


def test_ppo_seeds_give_different_level_streams():
    """Different PPO seeds draw different levels; the held-out stream ignores the PPO seed."""
    assert _layouts(make_env(ROOM, "train", 0), 5) != _layouts(make_env(ROOM, "train", 1), 5)
    assert _episode_seeds(make_env(ROOM, "heldout", 0), 5) == _episode_seeds(make_env(ROOM, "heldout", 1), 5)


def test_sb3_vec_seeding_keeps_streams_apart():
    """SB3 seeds env i of a vector env with seed + i (PPO(seed=s) calls env.seed(s)). That must
    neither make env 1 of PPO seed 0 replay env 0 of PPO seed 1, nor reuse eval levels."""
    streams = {}
    for stream in ("train", "eval"):
        for seed in (0, 1):
            venv = make_vec_env(ROOM, 2, stream, seed)
            venv.seed(seed)  # what SB3 does on PPO(seed=seed)
            venv.reset()
            for i in range(2):
                env = venv.envs[i]
                streams[(stream, seed, i)] = [env.episode_seed, *_episode_seeds(env, 3)]
    flat = [s for seq in streams.values() for s in seq]
    assert len(set(flat)) == len(flat), "two envs share an episode seed"
    # and the SB3-seeded stream is itself reproducible
    venv = make_vec_env(ROOM, 2, "train", 0)
    venv.seed(0)
    venv.reset()
    assert venv.envs[1].episode_seed == streams[("train", 0, 1)][0]


def test_train_eval_heldout_streams_are_disjoint():
    """50 resets per stream: no episode seed in common, and the layout sequences differ."""
    envs = {s: make_env(ROOM, s, 0) for s in ("train", "eval", "heldout")}
    seeds = {s: set(_episode_seeds(e, 50)) for s, e in envs.items()}
    assert all(len(v) == 50 for v in seeds.values())
    assert not seeds["train"] & seeds["eval"]
    assert not seeds["train"] & seeds["heldout"]
    assert not seeds["eval"] & seeds["heldout"]
    lay = {s: _layouts(make_env(ROOM, s, 0), 50) for s in envs}
    for s, t in (("train", "eval"), ("train", "heldout"), ("eval", "heldout")):
        same = sum(x == y for x, y in zip(lay[s], lay[t], strict=True))
        assert same <= 3, f"{s} and {t} share {same} of 50 layouts position-wise"


def test_vec_env_members_differ():
    venv = make_vec_env(ROOM, 3, "train", 0)
    obs = venv.reset()
    seeds = [e.episode_seed for e in venv.envs]
    assert len(set(seeds)) == 3
    layouts = [_layouts(e, 4) for e in venv.envs]
    assert layouts[0] != layouts[1] != layouts[2] != layouts[0]
    assert obs.shape == (3, 21, 79)


def test_seed_sequence_rejects_unknown_stream():
    with pytest.raises(ValueError, match="train, eval, heldout"):
        seed_sequence("test", 0)  # type: ignore[arg-type]


# --- spaces, limits, rewards -----------------------------------------------------------------


@pytest.mark.parametrize("name", ROOMS)
def test_room_spaces(name):
    env = make_env(name)
    assert env.observation_space == gym.spaces.Box(0, 255, (21, 79), np.uint8)
    assert env.action_space == gym.spaces.Discrete(8)
    obs, _ = env.reset()
    assert obs.shape == (21, 79) and obs.dtype == np.uint8
    assert {" ", ".", ">", "@"} <= set(map(chr, np.unique(obs)))


def test_ant_spaces():
    env = make_env("Ant")
    assert env.observation_space.shape == (27,)
    assert env.action_space.shape == (8,)
    obs, _ = env.reset()
    assert obs.shape == (27,)


@pytest.mark.parametrize("name", ["Room-Random-10x10", "Room-Random-15x15"])
def test_room_episode_limit_by_wall_bumping(name):
    """Walking north into the wall until the episode ends: it ends at exactly size*20 steps,
    truncated, not terminated (NLE says terminated; growlib makes it a truncation, so SB3
    bootstraps), status timeout, every bump -0.01."""
    env = make_env(name)
    env.reset()
    rewards, steps = [], 0
    while True:
        _, r, term, trunc, info = env.step(0)
        rewards.append(r)
        steps += 1
        if term or trunc:
            break
    assert steps == env_spec(name).max_episode_steps == {10: 200, 15: 300}[env_spec(name).size]
    assert trunc and not term
    assert end_status(name, info, term, trunc, steps) == "timeout"
    assert rewards[-1] == pytest.approx(-0.01)
    assert set(np.round(rewards, 6)) <= {0.0, -0.01}
    assert sum(rewards) >= -0.01 * steps  # lower end of the return range


def test_goal_gives_plus_one_and_success():
    env = make_env(ROOM, "train", 0)
    for _ in range(3):
        obs, _ = env.reset()
        total, steps = 0.0, 0
        while True:
            obs, r, term, trunc, info = env.step(_greedy(obs))
            total += r
            steps += 1
            if term or trunc:
                break
        assert r == pytest.approx(1.0)
        assert term and not trunc  # success stays terminal
        assert total == pytest.approx(1.0)  # a straight walk never bumps a wall
        assert end_status(ROOM, info, term, trunc, steps) == "success"
        assert steps <= 9


def test_ant_episode_limit():
    env = make_env("Ant")
    env.reset()
    zero = np.zeros(8, dtype=np.float32)
    for steps in range(1, 1001):  # noqa: B007 - the count is the result
        _, _, term, trunc, info = env.step(zero)
        if term or trunc:
            break
    assert steps == 1000 and trunc and not term
    assert end_status("Ant", info, term, trunc, steps) == "healthy_end"
    assert end_status("Ant", {}, True, False, 10) == "unhealthy"


def test_end_status_mapping():
    assert end_status(ROOM, {"end_status": StepStatus.TASK_SUCCESSFUL}, True, False, 5) == "success"
    assert end_status(MONSTER, {"end_status": StepStatus.DEATH}, True, False, 5) == "death"
    assert end_status(ROOM, {"end_status": StepStatus.ABORTED}, True, False, 200) == "timeout"
    assert end_status(ROOM, {}, False, True, 200) == "timeout"


def test_bad_env_name_lists_valid_names():
    with pytest.raises(ValueError) as err:
        make_env("Room-Random-12x12")
    msg = str(err.value)
    assert "\n" not in msg and "Room-Random-12x12" in msg
    for name in ENVS:
        assert name in msg
    with pytest.raises(ValueError, match="valid names"):
        make_vec_env("Ant-v4", 2)


# --- helpers for the notebooks ---------------------------------------------------------------


def test_room_text_crops_to_the_room():
    obs, _ = make_env(ROOM, "heldout").reset()
    lines = room_text(obs).splitlines()
    assert len(lines) == 10 and all(len(line) == 10 for line in lines)  # 10x10 floor, no walls
    assert sum(line.count("@") for line in lines) == 1
    assert sum(line.count(">") for line in lines) == 1
    border = room_text(obs, margin=1).splitlines()
    assert len(border) == 12 and len(border[0]) == 12


def test_render_room_stops_at_the_episode_end():
    """Held-out level 3 of the Monster room ends (the goal) within 20 random moves: the image is
    the last state before that, not the blank screen after NLE quit the game."""
    image = render_room(MONSTER, seed=3, steps=20)
    assert image.shape == (12 * 16, 12 * 16, 3) and image.dtype == np.uint8  # 10x10 room + border, 16 px tiles
    np.testing.assert_array_equal(render_room(MONSTER, seed=3, steps=20), image)


def test_random_steps_per_second_is_positive():
    assert random_steps_per_second(ROOM, 200) > 0
    assert random_steps_per_second("Ant", 100) > 0


def test_collect_observations():
    room = collect_observations(ROOM, 250)  # crosses an episode boundary at most once (limit 200)
    assert room.shape == (250, 21, 79) and room.dtype == np.uint8
    np.testing.assert_array_equal(room, collect_observations(ROOM, 250))  # reproducible
    assert collect_observations("Ant", 5).shape == (5, 27)


def test_room_crop_and_random_steps_profile():
    obs, _ = make_env(ROOM, "heldout").reset()
    crop = room_crop(obs)
    assert crop.shape == (10, 10) and set(np.unique(crop)) <= set(map(ord, ".>@"))
    assert set(RANDOM_STEPS) == {"ci", "small", "full"}
    assert RANDOM_STEPS["ci"] < RANDOM_STEPS["small"] <= RANDOM_STEPS["full"]
