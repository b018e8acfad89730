"""Fair spawns: rejection-sampled, no overlaps, no drone one step from the screen edge."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import DefenceConfig, DefenceCore, defence_v0

SIZES = [(n, n) for n in range(1, 9)] + [(2, 5), (5, 2)]


@pytest.mark.parametrize("n_blue,n_red", SIZES)
def test_no_overlap_no_edge_and_passive_games_last(n_blue, n_red):
    cfg = DefenceConfig(n_blue=n_blue, n_red=n_red, n_landmarks=2)
    core = DefenceCore(cfg, n_envs=1000)
    core.rng.seed(list(range(1000)))
    core.reset()
    pts = np.concatenate([core.pos, core.landmarks], axis=1)
    sizes = np.concatenate([core.size, core.landmark_sizes])
    dist = np.linalg.norm(pts[:, :, None] - pts[:, None], axis=-1) + np.eye(len(sizes)) * 9.0
    assert (dist >= sizes[:, None] + sizes[None]).all()
    r = np.linalg.norm(core.pos, axis=-1)
    assert r[:, n_blue:].max() <= cfg.screen_radius - cfg.one_step_reach("red")
    assert r[:, n_blue:].min() > cfg.intercept_radius
    assert r[:, :n_blue].max() <= max(cfg.restricted_radius, cfg.spawn_annuli()["blue"][1])
    # With both teams passive, no game of 1000 ends before step 3.
    for _ in range(3):
        _, _, terminated, _ = core.step(np.zeros((1000, cfg.n_agents, 3)))
        assert not terminated.any()


def test_small_teams_spawn_in_their_zones_and_large_blue_teams_widen():
    assert DefenceConfig(n_blue=4).spawn_annuli()["blue"][1] == 0.2
    r1 = DefenceConfig(n_blue=8).spawn_annuli()["blue"][1]
    assert 0.2 < r1 < DefenceConfig().intercept_radius


def test_spawn_is_uniform_by_area():
    cfg = DefenceConfig(n_blue=1, n_red=1)
    core = DefenceCore(cfg, n_envs=20_000)
    core.rng.seed(list(range(20_000)))
    core.reset()
    r = np.linalg.norm(core.pos, axis=-1)
    # P(|p| <= r) = r^2 / 0.2^2 for blue; the median radius is 0.2 / sqrt(2).
    assert abs(np.median(r[:, 0]) - 0.2 / np.sqrt(2)) < 0.003
    # red: uniform by area in 0.7 < |p| <= 1 - one step's reach (0.0566 by default)
    r1 = cfg.screen_radius - cfg.one_step_reach("red")
    assert abs(cfg.one_step_reach("red") - 0.04 * np.sqrt(2)) < 1e-12
    assert abs(np.median(r[:, 1]) - np.sqrt((0.7**2 + r1**2) / 2)) < 0.003


def test_too_many_drones_fail_with_the_limit_and_large_small_teams_work():
    with pytest.raises(ValueError, match="at most 32 fit"):
        DefenceConfig(n_blue=300)
    with pytest.raises(ValueError, match="red drones .* at most"):
        make_defence_vec_env(n_envs=1, n_red=300)
    env = defence_v0.parallel_env(n_blue=300, n_red=300, blue_size=0.004, red_size=0.004)
    obs, _ = env.reset(seed=0)
    obs, rew, *_ = env.step({a: np.full(3, 0.5, dtype=np.float32) for a in env.agents})
    assert len(obs) == 600 and all(np.isfinite(o).all() for o in obs.values())


#: Measured share of random-action games (uniform actions, ``max_cycles=4``) that an outcome ends before the
#: time limit, on steps 2-3: 4,000 games per size, seeds 0 and 1 (``make_defence_vec_env(n_envs=2000, ...)``).
EARLY_END_RATE = {(1, 1): 147 / 4000, (3, 3): 480 / 4000, (8, 8): 1218 / 4000, (2, 5): 740 / 4000,
                  (5, 2): 271 / 4000}
REFERENCE_GAMES = 4000
TEST_GAMES = 2000
#: Tolerance of the rate, in standard errors of the difference of two binomial shares (the test's and the
#: reference's): a correct game fails one size with probability about 6e-5 under another seed.
TOLERANCE_SE = 4.0


@pytest.mark.parametrize("n_blue,n_red", list(EARLY_END_RATE))
def test_random_play_lasts_max_cycles_unless_an_outcome_ends_it(n_blue, n_red):
    # PettingZoo's max_cycles_test wants random play to last exactly max_cycles; in this game random forces
    # can legitimately fly a red drone off screen (or into the zone) on steps 2-3, so that is a rate, not a
    # rule. The rules: no game ends on step 1 (fair spawns), none outlasts max_cycles, a game's recorded length
    # is its step count; and the share ended early matches the measured rate within the stated tolerance.
    # (test_pettingzoo_suite.py runs max_cycles_test itself where no outcome can come first.)
    max_cycles, n_agents = 4, n_blue + n_red
    env = make_defence_vec_env(n_envs=TEST_GAMES, n_blue=n_blue, n_red=n_red, seed=7, max_cycles=max_cycles)
    env.reset()
    rng = np.random.default_rng(7)
    low, high = env.action_space.low, env.action_space.high
    end_step = np.zeros(TEST_GAMES, dtype=int)
    for step in range(1, max_cycles + 1):
        actions = rng.uniform(low, high, size=(env.num_envs, *env.action_space.shape)).astype(np.float32)
        _, _, dones, infos = env.step(actions)
        dones = dones.reshape(TEST_GAMES, n_agents)
        assert (dones.all(axis=1) == dones.any(axis=1)).all(), "a game's drones end together"
        new = (end_step == 0) & dones[:, 0]
        for c in np.flatnonzero(new):
            assert infos[c * n_agents]["episode_team"]["length"] == step
            assert infos[c * n_agents]["outcome"] != "none"
        end_step[new] = step
    assert (end_step >= 2).all(), f"{(end_step == 1).sum()} games ended on step 1"
    assert (end_step > 0).all(), "a game outlasted max_cycles"
    p_ref = EARLY_END_RATE[(n_blue, n_red)]
    observed = float((end_step < max_cycles).mean())
    se = np.sqrt(p_ref * (1 - p_ref) * (1 / TEST_GAMES + 1 / REFERENCE_GAMES))
    assert abs(observed - p_ref) <= TOLERANCE_SE * se, (
        f"{observed:.3f} of {TEST_GAMES} random games ended before max_cycles, measured {p_ref:.3f} "
        f"(tolerance {TOLERANCE_SE * se:.3f}): the spawns or the physics changed; re-measure EARLY_END_RATE")
