"""PettingZoo's own test suite on ``defence_v0`` (docs/game.md §9), beyond the api / parallel-api /
parallel-seed tests of test_defence.py.

``max_cycles_test`` plays random actions and expects every game to last ``max_cycles`` steps; this game
ends earlier when an outcome comes first (a drone leaves the screen, a red drone gets in, every red is
tagged), so that test is run here on games in which no outcome can come first, and the early ends are
checked to be outcomes.
"""

from __future__ import annotations

import importlib
import time
import types
import warnings

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    bombardment_test,
    max_cycles_test,
    parallel_api_test,
    performance_benchmark,
    render_test,
    seed_test,
    state_test,
)
from pettingzoo.test.save_obs_test import check_save_obs

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import defence_v0

SUITE_SIZES = [(1, 1, 0), (3, 3, 2), (7, 7, 0)]


def seeded_module(seed: int, **kw) -> types.SimpleNamespace:
    """A module-like ``defence_v0`` for PettingZoo's ``max_cycles_test(mod)``, deterministic: each env's
    random streams are started from ``seed`` (the test's own ``reset()`` carries no seed and continues
    them) and its action spaces are seeded (the test samples them)."""
    def seeded(env):
        env.reset(seed=seed)
        for i, agent in enumerate(env.possible_agents):
            env.action_space(agent).seed(seed + i)
        return env

    return types.SimpleNamespace(parallel_env=lambda **k: seeded(defence_v0.parallel_env(**kw, **k)),
                                 env=lambda **k: seeded(defence_v0.env(**kw, **k)))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("n_blue,n_red", [(1, 1), (7, 7)])
def test_pettingzoos_max_cycles_test_passes_when_no_outcome_can_come_first(n_blue, n_red, seed):
    # Slow drones (speed <= 1e-3, dt = 0.1: at most 4e-4 travelled in a 4-step game): no red can get in, no
    # blue (spawned within 0.29 of the centre) can leave, no blue can reach a red (spawned beyond 0.7) to tag
    # it; a red can exit only if spawned within 4e-4 of the screen's edge (about 1 game in 100 at 7v7),
    # which these seeded games do not do.
    mod = seeded_module(seed, n_blue=n_blue, n_red=n_red, blue_max_speed=1e-3, red_max_speed=1e-3)
    max_cycles_test(mod)


@pytest.mark.parametrize("n_blue,n_red", [(1, 1), (7, 7)])
def test_max_cycles_is_the_length_of_every_game_without_an_outcome_in_both_apis(n_blue, n_red):
    """max_cycles_test's own two counts, at the study's physics: zero actions cause no outcome (drones
    spawn apart and at rest), so every game lasts exactly max_cycles steps, in the parallel API, in the AEC
    API (each agent acts max_cycles times, plus its final step(None)) and in the VecEnv."""
    for max_cycles in (1, 4, 9):
        par = defence_v0.parallel_env(n_blue=n_blue, n_red=n_red, max_cycles=max_cycles)
        par.reset(seed=max_cycles)
        steps = 0
        while par.agents:
            *_, infos = par.step({a: np.zeros(3, np.float32) for a in par.agents})
            steps += 1
        assert steps == max_cycles and infos["blue_0"]["outcome"] == "blue_win"
        aec = defence_v0.env(n_blue=n_blue, n_red=n_red, max_cycles=max_cycles)
        aec.reset(seed=max_cycles)
        counts = dict.fromkeys(aec.possible_agents, 0)
        for agent in aec.agent_iter():
            counts[agent] += 1
            *_, term, trunc, _ = aec.last()
            aec.step(None if term or trunc else np.zeros(3, np.float32))
        assert set(counts.values()) == {max_cycles + 1}
        venv = make_defence_vec_env(n_envs=3, n_blue=n_blue, n_red=n_red, max_cycles=max_cycles, seed=0)
        venv.reset()
        for t in range(1, 2 * max_cycles + 1):
            _, _, dones, infos = venv.step(np.zeros((venv.num_envs, 3), np.float32))
            assert dones.all() == (t % max_cycles == 0) and dones.any() == dones.all()
        assert infos[0]["episode_team"]["length"] == max_cycles


def test_random_games_that_end_before_max_cycles_end_on_an_outcome():
    """Why PettingZoo's max_cycles_test fails at 7v7 with random actions (2 games in 5): a red drone spawns
    up to one step's reach from the screen's edge, and a random force can take it out in 2 or 3 steps.
    That is the game's rule (docs/game.md §1 "Episode end"), not a miscounted time limit."""
    env = defence_v0.parallel_env(n_blue=7, n_red=7, max_cycles=4)
    ends = []
    for seed in range(20):
        env.reset(seed=seed)
        for i, agent in enumerate(env.possible_agents):
            env.action_space(agent).seed(seed + i)
        steps = 0
        while env.agents:
            *_, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
            steps += 1
        outcome = infos["blue_0"]["outcome"]
        ends.append((steps, outcome))
        assert steps <= 4
        if steps < 4:  # early: an outcome other than the time limit
            assert outcome in ("red_exit", "blue_exit", "red_win") or not env.core.active[0, 7:].any(), (seed, outcome)
    early = [e for e in ends if e[0] < 4]
    assert early and any(outcome == "red_exit" for _, outcome in early), ends


@pytest.mark.parametrize("n_blue,n_red,n_landmarks", SUITE_SIZES)
def test_pettingzoo_seed_test_aec(n_blue, n_red, n_landmarks):
    kw = dict(n_blue=n_blue, n_red=n_red, n_landmarks=n_landmarks)
    seed_test(lambda: defence_v0.env(**kw), num_cycles=60)


def test_pettingzoo_api_and_seed_tests_at_7v7_and_in_goal_mode():
    for kw in (dict(n_blue=7, n_red=7, n_landmarks=1), dict(n_blue=2, n_red=3, goal_conditioned=True)):
        parallel_api_test(defence_v0.parallel_env(**kw), num_cycles=40)
        api_test(defence_v0.env(**kw), num_cycles=40)
        seed_test(lambda kw=kw: defence_v0.env(**kw), num_cycles=40)


@pytest.mark.parametrize("n_blue,n_red,n_landmarks", SUITE_SIZES)
def test_pettingzoo_state_test(n_blue, n_red, n_landmarks):
    kw = dict(n_blue=n_blue, n_red=n_red, n_landmarks=n_landmarks)
    with warnings.catch_warnings():
        # Its advice that an unbounded state space is "probably too low/high": the state holds exact
        # velocities and comm values with no natural bound, as MPE's states (which it exempts by name).
        warnings.simplefilter("error")  # any other complaint (NaN / inf states, shape changes) fails
        warnings.filterwarnings("ignore", message=".*state space value is (-)?infinity")
        state_test(defence_v0.env(**kw), defence_v0.parallel_env(**kw), num_cycles=40)


def test_pettingzoo_render_test_both_modes(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # the "human" window, headless
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    # The window paces frames at render_fps (10: 0.1 s a frame); the test needs no pacing.
    monkeypatch.setitem(defence_v0.DefenceParallelEnv.metadata, "render_fps", 1000)
    envs = []

    def make(render_mode=None):
        envs.append(defence_v0.env(n_blue=1, n_red=1, render_mode=render_mode))
        return envs[-1]

    try:
        render_test(make)
    finally:
        for env in envs:
            env.close()


def test_pettingzoo_bombardment_test():
    bombardment_test(defence_v0.env(n_blue=3, n_red=3, n_landmarks=1), cycles=100)


def test_pettingzoo_performance_benchmark_runs(monkeypatch, capsys):
    # The module, not the function pettingzoo.test re-exports under the same name.
    bench = importlib.import_module("pettingzoo.test.performance_benchmark")
    start = time.time()
    # Its loop runs for 5 s of the clock it reads; a clock 20x fast makes that 0.25 s here.
    monkeypatch.setattr(bench, "time", types.SimpleNamespace(time=lambda: start + 20 * (time.time() - start)))
    performance_benchmark(defence_v0.env(n_blue=3, n_red=3))
    out = capsys.readouterr().out
    assert "Finished performance benchmark" in out and "turns per second" in out


def test_pettingzoo_save_obs_test_does_not_apply():
    """save_obs saves image observations; the game's are vectors (docs/game.md §9)."""
    env = defence_v0.env(n_blue=1, n_red=1)
    env.reset(seed=0)
    with pytest.raises(AssertionError, match="0 to 255"):
        check_save_obs(env)
