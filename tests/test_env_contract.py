"""The registered ids honour gymnasium's contracts (``check_env``, seeding, spec round trip); time
limits are truncations of the real last state; Ant's reward is the thesis's Eq. 4.1; the study's own seed streams give
exactly the levels they gave before the ids were made seedable."""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from growlib import nethack
from growlib.envs import ENVS, end_status, make_env, make_vec_env
from growlib.nethack import NETHACK_CLOCK, nethack_clock

ROOM = "Room-Random-10x10"
ROOMS = [n for n, s in ENVS.items() if s.kind == "minihack"]
IDS = [s.gym_id for s in ENVS.values()]
NORTH = 0  # MiniHack compass action 0: into the room's north wall, never towards the goal

# Recorded with the code before the registered ids were made seedable (growlib.envs at commit
# 9548595): make_env(name, stream, seed, index, stage), reset(seed=<reset seed>) for the first of
# 3 episodes, 10 fixed random actions per MiniHack episode.
COMBOS = {  # (stream, PPO seed, index, stage, reset seed) -> episode seeds of the 3 episodes
    ("train", 0, 0, 0, None): (2396533472756491261, 2154503259361522497, 3157849010362205757),
    ("train", 3, 1, 0, None): (2484210782682696622, 3647787088566263454, 3101921110623870376),
    ("train", 0, 0, 2, None): (3330822839131154657, 2294841694007006281, 3223428475738730116),
    ("eval", 1, 0, 0, None): (2849071317520602524, 613893378800700859, 4078168505809965856),
    ("heldout", 0, 0, 0, None): (987497522882821842, 4561105311671726860, 4426243383187050789),
    ("heldout", 5, 2, 1, None): (2529831074689656222, 223880722832551040, 3426619721976287847),
    ("train", 0, 1, 0, 4): (1396171278122375232, 2493368943766811692, 320259197910516858),  # SB3's venv.seed()
}
OBS_SHA = {  # env -> sha256[:16] of the observations of those episodes, one per entry of COMBOS
    "Room-Random-10x10": ("73ffcf2e588c1678", "40ad8a933c8322df", "16392275a501b4cc", "4636721d41183302",
                          "6cb9eed57182be57", "7cb92f41ae11a50d", "e36983d51bdda351"),
    "Room-Monster-10x10": ("047a8f4fad26337c", "364e7239143fe4db", "ebcc982af536f4b7", "c6a8fdeee219a22b",
                           "ec9c0519f92b8dc1", "419983738eba1dbd", "7f177cae3302e1b2"),
    "Room-Random-15x15": ("eebb0e342ac25ac8", "c85a710f030a68ec", "421a84a63543f60b", "20e3175008d2268d",
                          "59e47bc578ca7a92", "8d72b0b8e90fdbed", "ccb68843b5d1ba25"),
    "Room-Monster-15x15": ("d0a5e506c2f3354e", "d2ab8a65522722e4", "e30a9f1af2e7b7ad", "e0899f231a4a5694",
                           "deeac1981b64ebe8", "9b61f6ff17ac2d47", "3b477df7546cfe93"),
    "Ant": ("60d3405a29060ee9", "7165b3733bad25fb", "cf0df24cf0859e42", "4d36bdf98549a14e",
            "5b557b4606257770", "20fb6d5d45b03449", "b80633c3c18dcc84"),
}  # fmt: skip


def _fingerprint(name: str, stream, seed: int, index: int, stage: int, reset_seed: int | None):
    """(episode seeds, sha256[:16] of the observations) of 3 episodes of one study env."""
    env = make_env(name, stream, seed, index, stage)
    rng = np.random.default_rng(0)
    seeds, h = [], hashlib.sha256()
    for ep in range(3):
        obs, _ = env.reset(seed=reset_seed if ep == 0 else None)
        seeds.append(env.episode_seed)
        h.update(np.ascontiguousarray(obs).tobytes())
        if ENVS[name].kind == "minihack":
            for a in rng.integers(0, 8, size=10):
                obs, _, term, trunc, _ = env.step(int(a))
                h.update(obs.tobytes())
                if term or trunc:
                    break
    env.close()
    return tuple(seeds), h.hexdigest()[:16]


@pytest.mark.parametrize("name", list(ENVS))
def test_study_seed_streams_are_unchanged(name):
    for (combo, seeds), sha in zip(COMBOS.items(), OBS_SHA[name], strict=True):
        assert _fingerprint(name, *combo) == (seeds, sha), combo


# --- NetHack's clock -------------------------------------------------------------------------


def _local_midnight_tz() -> str:
    """A POSIX TZ under which the local time is 00:10 now (``XXX+h:mm``: local = UTC - h:mm)."""
    now = time.gmtime()
    minutes = now.tm_hour * 60 + now.tm_min - 10
    sign, minutes = ("+", minutes) if minutes >= 0 else ("-", -minutes)
    return f"XXX{sign}{minutes // 60}:{minutes % 60:02d}"


def test_monster_rooms_play_the_same_at_midnight(monkeypatch):
    """At midnight NetHack plays other moves (a seeded Monster room's held-out combo gave other
    observations in CI at 00:2x UTC); pinned, it gives the recorded ones, and the process's own
    local time is back after every step."""
    name = "Room-Monster-10x10"
    tz = _local_midnight_tz()
    monkeypatch.setenv("TZ", tz)
    time.tzset()
    try:
        assert time.localtime().tm_hour == 0
        for (combo, seeds), sha in zip(COMBOS.items(), OBS_SHA[name], strict=True):
            assert _fingerprint(name, *combo) == (seeds, sha), combo
        assert time.localtime().tm_hour == 0 and os.environ["TZ"] == tz
    finally:
        monkeypatch.undo()
        time.tzset()


def test_a_removed_zone_file_is_written_again_at_the_next_reset():
    """A cleaner of the temporary folder must not leave NetHack on UTC: reset writes it again."""
    env = make_env("Room-Monster-10x10")
    env.reset()
    zone = Path(nethack._clock_tz(time.time())[1:])  # TZ is ":<path>"
    zone.unlink()
    env.reset()
    assert zone.exists()


class _Tm(ctypes.Structure):  # C's struct tm, as glibc lays it out
    _fields_ = [(f, ctypes.c_int) for f in ("sec", "min", "hour", "mday", "mon", "year", "wday", "yday", "isdst")]
    _fields_ += [("gmtoff", ctypes.c_long), ("zone", ctypes.c_char_p)]


def _c_localtime(t: float) -> _Tm:
    """The C library's localtime(), which NetHack calls (and which rereads TZ, as Python's does not), copied out of
    the C library's one static struct (which the next localtime() of anyone, Python's included, overwrites)."""
    libc = ctypes.CDLL(None)
    libc.localtime.restype = ctypes.POINTER(_Tm)
    return _Tm.from_buffer_copy(libc.localtime(ctypes.byref(ctypes.c_long(int(t)))).contents)


def test_the_pinned_clock_is_a_plain_weekday_daytime():
    """Within ``nethack_clock`` C's localtime() is NETHACK_CLOCK's day, 08:00-19:59, at every
    instant of the next 120 days (a zone covers 123 or more): not a full / new moon (NetHack's own
    formula), not a Friday the 13th, not night; on leaving, local time is the process's own again."""
    now = time.time()
    with nethack_clock():
        for t in np.arange(now, now + 120 * 86400, 2357.0):
            lt = _c_localtime(t)
            assert (lt.year + 1900, lt.mon + 1, lt.mday) == NETHACK_CLOCK[:3] and 8 <= lt.hour < 20, t
    assert time.localtime(now)[:6] == time.localtime(time.mktime(time.localtime(now)))[:6]
    assert time.localtime(now).tm_year != NETHACK_CLOCK[0] and _c_localtime(now).year + 1900 != NETHACK_CLOCK[0]
    goldn = lt.year % 19 + 1
    epact = (11 * goldn + 18) % 30
    epact += (epact == 25 and goldn > 11) or epact == 24
    phase = ((((lt.yday + epact) * 6) + 11) % 177 // 22) & 7  # hacklib.c's phase_of_the_moon()
    assert phase not in (0, 4) and not (lt.wday == 5 and lt.mday == 13)


# --- time limits ------------------------------------------------------------------------------


def _walk_north(env: gym.Env, limit: int = 1000, seed: int = 1):
    """Step into the north wall until the episode ends: (steps, last two observations, flags, info).
    Seed 1 gives a level whose goal is not north of the start, in both make_env and gym.make (an
    unseeded level could put the stairs one step north: the episode then succeeds at once)."""
    obs, _ = env.reset(seed=seed)
    for steps in range(1, limit + 1):  # noqa: B007 - the count is the result
        prev = obs
        obs, _, term, trunc, info = env.step(NORTH)
        if term or trunc:
            return steps, prev, obs, term, trunc, info
    raise AssertionError(f"no end within {limit} steps")


@pytest.mark.parametrize("make", [lambda: make_env(ROOM), lambda: gym.make(f"growlib/{ROOM}-v0")])
def test_room_time_limit_is_a_truncation_of_the_real_last_state(make):
    """A real episode that runs out of time: at 200 steps truncated=True, terminated=False,
    status timeout, and the observation is the room itself (NLE's own limit quit the game first
    and returned the screen after quitting)."""
    env = make()
    assert env.spec.max_episode_steps == 200
    steps, prev, last, term, trunc, info = _walk_north(env)
    assert (steps, term, trunc) == (200, False, True)
    assert end_status(ROOM, info, term, trunc, steps) == "timeout"
    np.testing.assert_array_equal(last, prev)  # one more bump into the wall changes nothing
    assert {ord("@"), ord(">")} <= set(np.unique(last))


def test_room_time_limit_follows_gym_make():
    env = gym.make(f"growlib/{ROOM}-v0", max_episode_steps=30)
    steps, *_, term, trunc, _ = _walk_north(env)
    assert (steps, term, trunc) == (30, False, True)


def test_room_time_limit_is_a_truncation_in_sb3():
    """SB3's DummyVecEnv marks the timeout (``TimeLimit.truncated``) and keeps the last state as
    ``terminal_observation``, which PPO bootstraps from (not the next episode's first state:
    NLE overwrites its observation buffers in place)."""
    venv = make_vec_env(ROOM, 1)
    obs = venv.reset()
    for steps in range(1, 301):  # noqa: B007 - the count is the result
        prev = obs.copy()
        obs, _, dones, infos = venv.step(np.array([NORTH]))
        if dones[0]:
            break
    info = infos[0]
    assert steps == 200 and info["TimeLimit.truncated"] is True
    np.testing.assert_array_equal(info["terminal_observation"], prev[0])
    assert not np.array_equal(info["terminal_observation"], obs[0])  # obs[0]: the next episode


def test_monster_death_stays_terminal():
    """Random actions in the Monster room until the agent dies (episode 7 of this stream)."""
    env = make_env("Room-Monster-10x10", "train", 0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.reset()
        for steps in range(1, 201):  # noqa: B007 - the count is the result
            _, _, term, trunc, info = env.step(int(rng.integers(8)))
            if term or trunc:
                break
        if end_status("Room-Monster-10x10", info, term, trunc, steps) == "death":
            assert term and not trunc and steps < 200
            return
    raise AssertionError("no death in 20 episodes")


# --- Ant --------------------------------------------------------------------------------------


@pytest.mark.parametrize("make", [lambda: make_env("Ant"), lambda: gym.make("growlib/Ant-v0")])
def test_ant_reward_is_eq_4_1(make):
    """reward = healthy + forward - control cost, no contact cost, on real random steps (Ant-v5's
    info holds the control and contact costs negated: ``reward_ctrl = -ctrl_cost``)."""
    env = make()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (27,) and env.observation_space.shape == (27,)
    env.action_space.seed(0)
    for _ in range(50):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert obs.shape == (27,)
        assert info["reward_contact"] == 0.0
        assert info["reward_ctrl"] < 0 and info["reward_survive"] in (0.0, 1.0)
        assert r == pytest.approx(info["reward_survive"] + info["reward_forward"] + info["reward_ctrl"], abs=1e-12)
        if term or trunc:
            break


# --- registration, seeding, check_env -------------------------------------------------------------


def test_import_growlib_registers_the_ids_cheaply():
    code = (
        "import sys, gymnasium, growlib\n"
        f"missing = [i for i in {IDS!r} if i not in gymnasium.registry]\n"
        "assert not missing, missing\n"
        "heavy = [m for m in ('torch', 'stable_baselines3', 'minihack', 'mujoco') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("env_id", [s.gym_id for s in ENVS.values() if s.kind == "minihack"])
def test_registered_room_reset_seed_gives_reproducible_levels(env_id):
    env = gym.make(env_id)
    first = lambda seed=None: env.reset(seed=seed)[0].copy()  # noqa: E731 - copies: NLE reuses its buffers
    a = first(7)
    rng_a = env.unwrapped.np_random.bit_generator.state
    later_a = [first() for _ in range(2)]
    b = first(7)
    later_b = [first() for _ in range(2)]
    np.testing.assert_array_equal(a, b)
    for x, y in zip(later_a, later_b, strict=True):  # reset() after reset(seed=7) repeats too
        np.testing.assert_array_equal(x, y)
    env.reset(seed=7)
    assert env.unwrapped.np_random.bit_generator.state == rng_a  # np_random is seeded as well
    others = [gym.make(env_id).reset(seed=s)[0].tobytes() for s in (8, 9, 10)]
    assert len({a.tobytes(), *others}) == 4  # different seeds, different levels


def test_registered_room_without_seed_is_not_fixed():
    env = gym.make(f"growlib/{ROOM}-v0")
    assert len({env.reset()[0].tobytes() for _ in range(5)}) > 1


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(env_id):
    """gymnasium's checker on the env a user makes from the id: no error, and no warning but the
    unbounded-Box ones (Ant's observation) and the one check_env gives every ``gym.make`` env
    (it carries gymnasium's OrderEnforcing / TimeLimit wrappers). Ant's render modes need a display
    (MuJoCo's "human" mode aborts the process without one): its render check is skipped."""
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=env_id.startswith("growlib/Ant"))
    allowed = ("infinity. This is probably too", "is different from the unwrapped version")
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in allowed)]
    assert not unexpected
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_spec_round_trip_and_reset_options(env_id):
    env = gym.make(env_id)
    remade = gym.make(env.spec)
    assert str(remade) == str(env) and remade.spec == env.spec
    assert env.spec.make() is not None
    obs, _ = remade.reset(seed=3, options={})  # NLE 1.3.0 raised KeyError: 'wizkit_items'
    assert obs in remade.observation_space
    np.testing.assert_array_equal(obs, env.reset(seed=3)[0])


@pytest.mark.parametrize("name", ROOMS)
def test_study_envs_accept_reset_options(name):
    env = make_env(name)
    obs, _ = env.reset(options={})
    assert obs.shape == (21, 79)
