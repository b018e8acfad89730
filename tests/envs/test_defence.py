"""The game of docs/design.md "The game" through its PettingZoo front end."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from sb3_marl_gnn import make_defence_vec_env
from sb3_marl_gnn.envs import DefenceConfig, defence_v0
from sb3_marl_gnn.envs.core import OTHER_FEATURES, ObservationLayout
from sb3_marl_gnn.envs.heuristics import scripted_blue, scripted_red

SIZES = [(1, 1), (2, 2), (3, 3), (1, 3), (5, 2), (8, 8)]


def quiet(**kw):
    """An env without radar/comm noise, for exact checks."""
    return defence_v0.parallel_env(radar_pos_noise=0.0, radar_vel_noise=0.0, comm_noise=0.0, **kw)


def zero_actions(env):
    return {a: np.zeros(3, dtype=np.float32) for a in env.agents}


def slots(obs, env, kind):
    lay = env.core.layout
    part = obs[lay.teammates] if kind == "team" else obs[lay.opponents]
    return part.reshape(-1, OTHER_FEATURES)


@pytest.mark.parametrize("n_landmarks", [0, 2])
@pytest.mark.parametrize("n_blue,n_red", SIZES)
def test_pettingzoo_api(n_blue, n_red, n_landmarks):
    kwargs = dict(n_blue=n_blue, n_red=n_red, n_landmarks=n_landmarks)
    parallel_api_test(defence_v0.parallel_env(**kwargs), num_cycles=60)
    api_test(defence_v0.env(**kwargs), num_cycles=60)
    parallel_seed_test(lambda: defence_v0.parallel_env(**kwargs), num_cycles=60)


@pytest.mark.parametrize("n_landmarks", [0, 3])
@pytest.mark.parametrize("n_blue,n_red", SIZES)
def test_spaces_render_pickle(n_blue, n_red, n_landmarks):
    env = defence_v0.parallel_env(n_blue=n_blue, n_red=n_red, n_landmarks=n_landmarks, render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    expected = 1 + 2 * n_landmarks + 12 * max(n_blue, n_red)
    rng = np.random.default_rng(0)
    for _ in range(40):
        for agent, o in obs.items():
            assert o.shape == (expected,)
            assert env.observation_space(agent).contains(o)
        assert env.state().shape == env.state_space.shape
        if not env.agents:
            obs, _ = env.reset()
            continue
        obs, *_ = env.step({a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5  # zones and drones are drawn
    clone = pickle.loads(pickle.dumps(env))
    acts = {a: np.full(3, 0.3, dtype=np.float32) for a in env.agents} if env.agents else None
    if acts:
        o1 = env.step(acts)[0]
        o2 = clone.step(acts)[0]
        for a in o1:
            np.testing.assert_array_equal(o1[a], o2[a])


def test_spawn_zones():
    env = defence_v0.parallel_env(n_blue=8, n_red=8, n_landmarks=8)
    cfg = env.config
    for seed in range(20):
        env.reset(seed=seed)
        r = np.linalg.norm(env.core.pos[0], axis=1)
        # 8 blues do not fit apart in the restricted disc: their spawn disc widens (docs/game.md §1)
        assert np.all(r[:8] <= cfg.spawn_annuli()["blue"][1]) and cfg.spawn_annuli()["blue"][1] < cfg.intercept_radius
        assert np.all((r[8:] > cfg.intercept_radius) & (r[8:] <= cfg.screen_radius - cfg.one_step_reach("red")))
        lm = np.linalg.norm(env.core.landmarks[0], axis=1)
        assert np.all((lm > cfg.restricted_radius) & (lm <= cfg.intercept_radius))


# ---------------------------------------------------------------- outcome table
TOWARDS = {"blue_0": np.array([1.0, 0.0, 0.0], dtype=np.float32),
           "red_0": np.array([-1.0, 0.0, 0.0], dtype=np.float32)}


def run_case(positions, actions=None, steps=1, **kw):
    env = quiet(**kw)
    env.reset(seed=0, options={"positions": positions})
    out = None
    for _ in range(steps):
        acts = zero_actions(env)
        acts.update(actions or {})
        out = env.step(acts)
    return env, out


def test_red_win():
    _, (_, rew, term, trunc, infos) = run_case(
        {"blue_0": (0.0, -0.15), "red_0": (0.1, 0.05)}, n_blue=1, n_red=1)
    assert all(term.values()) and not any(trunc.values())
    assert infos["red_0"]["outcome"] == "red_win"
    assert rew == {"blue_0": -10.0, "red_0": 10.0}
    assert infos["red_0"]["is_success"] and not infos["blue_0"]["is_success"]


def test_blue_exit():
    _, (_, rew, term, _, infos) = run_case(
        {"blue_0": (0.99, 0.0), "blue_1": (0.0, 0.0), "red_0": (0.0, 0.8), "red_1": (-0.8, 0.0)},
        actions={"blue_0": np.array([1.0, 0.0, 0.0], dtype=np.float32)}, n_blue=2, n_red=2)
    assert infos["blue_0"]["outcome"] == "blue_exit"
    assert rew["blue_0"] == rew["blue_1"] == -10.0 and rew["red_0"] == rew["red_1"] == 0.0


def test_red_exit():
    _, (_, rew, _, _, infos) = run_case(
        {"blue_0": (0.0, 0.0), "red_0": (0.99, 0.0)},
        actions={"red_0": np.array([1.0, 0.0, 0.0], dtype=np.float32)}, n_blue=1, n_red=1)
    assert infos["red_0"]["outcome"] == "red_exit"
    assert rew == {"blue_0": 0.0, "red_0": -10.0}


def test_blue_win_by_time_limit():
    env, (_, rew, term, trunc, infos) = run_case(
        {"blue_0": (0.0, 0.0), "red_0": (0.8, 0.0)}, steps=4, n_blue=1, n_red=1, max_cycles=4)
    assert all(term.values()) and not any(trunc.values())
    assert infos["blue_0"]["outcome"] == "blue_win"
    assert rew == {"blue_0": 10.0, "red_0": -10.0}
    assert env.agents == []


def test_no_outcome_before_time_limit():
    _, (_, rew, term, _, infos) = run_case(
        {"blue_0": (0.0, 0.0), "red_0": (0.8, 0.0)}, steps=3, n_blue=1, n_red=1, max_cycles=4)
    assert not any(term.values()) and "outcome" not in infos["blue_0"]
    assert rew == {"blue_0": 0.0, "red_0": 0.0}


def test_blue_win_when_every_red_disabled_with_tag_reward():
    # Tags are judged after the physics step, as MPE judges collisions: approach from just apart.
    _, (_, rew, term, _, infos) = run_case(
        {"blue_0": (0.5, 0.0), "red_0": (0.66, 0.0)}, n_blue=1, n_red=1, actions=TOWARDS)
    assert infos["blue_0"]["outcome"] == "blue_win" and all(term.values())
    assert rew == {"blue_0": 11.0, "red_0": -11.0}  # +-10 for the win, +-1 for the tag
    assert infos["blue_0"]["tags"] == 1


def test_tag_reward_params_and_first_condition_decides():
    _, (_, rew, _, _, infos) = run_case(
        {"blue_0": (0.5, 0.0), "blue_1": (0.0, 0.0), "red_0": (0.66, 0.0), "red_1": (-0.8, 0.0)},
        n_blue=2, n_red=2, tag_reward=2.5, actions=TOWARDS)
    assert "outcome" not in infos["blue_0"]
    assert rew["blue_0"] == rew["blue_1"] == 2.5 and rew["red_0"] == rew["red_1"] == -2.5
    # red_win and blue_exit on the same step: red_win comes first in the table.
    _, (_, rew, _, _, infos) = run_case(
        {"blue_0": (0.99, 0.0), "blue_1": (0.0, -0.15), "red_0": (0.1, 0.05), "red_1": (-0.8, 0.0)},
        actions={"blue_0": np.array([1.0, 0.0, 0.0], dtype=np.float32)}, n_blue=2, n_red=2, big_reward=7.0)
    assert infos["red_0"]["outcome"] == "red_win"
    assert rew["blue_0"] == -7.0 and rew["red_0"] == 7.0


def test_disabled_red_stops():
    env = quiet(n_blue=1, n_red=2)
    env.reset(seed=0, options={"positions": {"blue_0": (0.5, 0.0), "red_0": (0.66, 0.0), "red_1": (0.0, 0.85)}})
    acts = zero_actions(env)
    acts.update(TOWARDS)
    _, rew, term, _, _ = env.step(acts)
    assert not any(term.values())
    assert not env.core.active[0, 1] and env.core.active[0, 2]
    assert rew["blue_0"] == 1.0 and rew["red_0"] == rew["red_1"] == -1.0
    frozen = env.core.pos[0, 1].copy()
    push = {a: np.array([1.0, 1.0, 1.0], dtype=np.float32) for a in env.agents}
    push["blue_0"] = np.array([0.0, -1.0, 0.0], dtype=np.float32)
    push["red_1"] = np.zeros(3, dtype=np.float32)
    for _ in range(3):
        obs, rew, term, _, _ = env.step(push)
        np.testing.assert_allclose(env.core.pos[0, 1], frozen, atol=1e-12)
        np.testing.assert_array_equal(env.core.vel[0, 1], 0.0)
        assert not any(term.values())
    own = obs["red_0"][env.core.layout.own]
    assert own[4] == 0.0 and own[2] == own[3] == 0.0  # status 0, velocity 0
    assert env.core.comm_claim[0, 1] == 0.0  # disabled drones are silent


def test_disabled_red_inside_restricted_zone_cannot_win():
    env = quiet(n_blue=1, n_red=2)
    env.reset(seed=0, options={"positions": {"blue_0": (0.0, -0.15), "red_0": (0.05, 0.05), "red_1": (0.0, 0.85)},
                               "active": {"red_0": False}})
    _, rew, term, _, _ = env.step(zero_actions(env))
    assert not any(term.values()) and rew["red_0"] == 0.0
    env.reset(seed=0, options={"positions": {"blue_0": (0.0, -0.15), "red_0": (0.05, 0.05), "red_1": (0.0, 0.85)}})
    _, rew, term, _, infos = env.step(zero_actions(env))  # the same drone, active, wins
    assert infos["red_0"]["outcome"] == "red_win"


# ---------------------------------------------------------------- observations
def test_radar_noise_only_outside_drone_zone():
    env = defence_v0.parallel_env(n_blue=3, n_red=1)
    inside, outside = [], []
    for seed in range(5):
        obs, _ = env.reset(seed=seed, options={"positions": {
            "blue_0": (0.0, 0.0), "blue_1": (0.1, 0.0), "blue_2": (0.0, -0.5), "red_0": (0.0, 0.9)}})
        team = slots(obs["blue_0"], env, "team")
        opp = slots(obs["blue_0"], env, "opp")
        inside.append(team[0, :2] - (0.1, 0.0))
        outside.append(team[1, :2] - (0.0, -0.5))
        outside.append(opp[0, :2] - (0.0, 0.9))
    np.testing.assert_allclose(np.array(inside), 0.0, atol=1e-6)
    assert np.all(np.abs(np.array(outside)) > 1e-4)
    assert 0.02 < np.std(np.array(outside)) < 0.3  # radar std 0.1


def test_red_sees_only_inside_its_zone_and_no_cross_team_comm():
    env = defence_v0.parallel_env(n_blue=2, n_red=2)
    obs, _ = env.reset(seed=0, options={"positions": {
        "blue_0": (0.0, 0.0), "blue_1": (0.55, 0.6), "red_0": (0.7, 0.6), "red_1": (-0.8, 0.0)}})
    acts = {a: np.array([0.0, 0.0, 1.0], dtype=np.float32) for a in env.agents}
    obs, *_ = env.step(acts)
    opp = slots(obs["red_0"], env, "opp")
    rel = env.core.pos[0, 1] - env.core.pos[0, 2]
    np.testing.assert_allclose(opp[1, :2], rel, atol=1e-5)  # blue_1 inside red_0's zone: exact
    assert opp[1, 4] == 1.0
    np.testing.assert_array_equal(opp[0], 0.0)  # blue_0 beyond the zone: unseen
    for agent in env.agents:
        np.testing.assert_array_equal(slots(obs[agent], env, "opp")[:, 5], 0.0)


def test_comm_action_reaches_teammates_and_comm_state():
    env = quiet(n_blue=2, n_red=3)
    env.reset(seed=0, options={"positions": {
        "blue_0": (0.0, 0.0), "blue_1": (0.0, 0.1), "red_0": (0.2, 0.0), "red_1": (-0.15, 0.1),
        "red_2": (0.0, -0.9)}})
    acts = zero_actions(env)
    acts["blue_1"] = np.array([0.0, 0.0, 0.0], dtype=np.float32)  # claims half of 3 opponents
    acts["red_0"] = np.array([0.0, 0.0, 1.0], dtype=np.float32)  # claims both blues
    obs, _, _, _, infos = env.step(acts)
    np.testing.assert_allclose(slots(obs["blue_0"], env, "team")[0, 5], 1.5, atol=1e-6)
    red_slots = slots(obs["red_1"], env, "team")
    np.testing.assert_allclose(red_slots[0, 5], 2.0, atol=1e-6)  # red_0's claim heard by red_1
    own = obs["blue_0"][env.core.layout.own]
    assert own[5] == 2.0 and infos["blue_0"]["comm_state"] == 2.0  # red_0 and red_1 within 0.25
    assert infos["red_0"]["comm_claim"] == 2.0


def test_observation_layout_table_matches_docstring():
    lay = ObservationLayout(n_landmarks=2, n_slots=3)
    assert lay.size == 1 + 4 + 6 + 12 + 18
    assert [r[1:] for r in lay.table()] == [(0, 1), (1, 5), (5, 11), (11, 23), (23, 41)]
    assert "Observation layout" in defence_v0.__doc__


def test_state_is_exact_global_state():
    env = defence_v0.parallel_env(n_blue=2, n_red=1, n_landmarks=1)
    env.reset(seed=3)
    s = env.state()
    core = env.core
    np.testing.assert_allclose(s[3:9], core.pos[0].reshape(-1), atol=1e-6)
    assert s.shape == (1 + 2 + 7 * 3,)


# ---------------------------------------------------------------- bad input
def test_bad_input_errors():
    with pytest.raises(ValueError, match="valid parameters are"):
        defence_v0.parallel_env(blue_sise=0.1)
    with pytest.raises(ValueError, match="at least one drone"):
        defence_v0.parallel_env(n_blue=0)
    with pytest.raises(ValueError, match="restricted_radius < intercept_radius"):
        defence_v0.parallel_env(intercept_radius=0.1)
    with pytest.raises(ValueError, match="render_mode"):
        defence_v0.parallel_env(render_mode="ascii")
    env = defence_v0.parallel_env(n_blue=1, n_red=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step({"blue_0": np.zeros(2), "red_0": np.zeros(3)})
    with pytest.raises(ValueError, match="NaN"):
        env.step({"blue_0": np.array([np.nan, 0, 0]), "red_0": np.zeros(3)})
    with pytest.raises(ValueError, match="missing"):
        env.step({"blue_0": np.zeros(3)})
    with pytest.raises(ValueError, match="positions"):
        env.reset(options={"positions": np.zeros((5, 2))})


def test_out_of_range_actions_are_clipped():
    a = quiet(n_blue=1, n_red=1)
    b = quiet(n_blue=1, n_red=1)
    pos = {"blue_0": (0.0, 0.0), "red_0": (0.0, 0.8)}
    a.reset(seed=0, options={"positions": pos})
    b.reset(seed=0, options={"positions": pos})
    oa = a.step({"blue_0": np.array([50.0, -3.0, 9.0]), "red_0": np.zeros(3)})[0]
    ob = b.step({"blue_0": np.array([1.0, -1.0, 1.0]), "red_0": np.zeros(3)})[0]
    np.testing.assert_array_equal(oa["blue_0"], ob["blue_0"])


def test_config_dataclass_holds_every_parameter():
    cfg = DefenceConfig()
    assert (cfg.blue_size, cfg.blue_drone_radius, cfg.blue_max_accel, cfg.red_max_speed) == (0.075, 0.25, 4.0, 1.0)
    assert (cfg.dt, cfg.damping, cfg.contact_force, cfg.contact_margin) == (0.1, 0.25, 1e2, 1e-3)
    assert cfg.red_goals == (0.3, 0.275, 0.25, 0.225, 0.2)
    assert cfg.blue_goals == (24, 26, 28, 30)
    env = defence_v0.parallel_env(red_size=0.1, max_cycles=10)
    assert env.config.red_size == 0.1 and env.config.blue_goals == (4, 6, 8, 10)


def test_raw_env_is_the_aec_env_as_in_pettingzoo():
    from pettingzoo import AECEnv
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    raw = defence_v0.raw_env(n_blue=1, n_red=1)
    assert isinstance(raw, AECEnv) and not isinstance(raw, OrderEnforcingWrapper)
    assert isinstance(defence_v0.env(n_blue=1, n_red=1), OrderEnforcingWrapper)
    raw.reset(seed=0)
    assert raw.agent_selection == "blue_0"


# ---------------------------------------------------------------- outcome-reward options
def test_exit_penalty_is_paid_on_top_of_the_exit_loss():
    _, (_, rew, _, _, infos) = run_case(
        {"blue_0": (0.0, 0.0), "red_0": (0.99, 0.0)},
        actions={"red_0": np.array([1.0, 0.0, 0.0], dtype=np.float32)}, n_blue=1, n_red=1, exit_penalty=5.0)
    assert infos["red_0"]["outcome"] == "red_exit"
    assert rew == {"blue_0": 0.0, "red_0": -15.0}
    _, (_, rew, _, _, infos) = run_case(
        {"blue_0": (0.99, 0.0), "red_0": (0.0, 0.8)},
        actions={"blue_0": np.array([1.0, 0.0, 0.0], dtype=np.float32)}, n_blue=1, n_red=1, exit_penalty=2.5)
    assert infos["blue_0"]["outcome"] == "blue_exit" and rew == {"blue_0": -12.5, "red_0": 0.0}


def test_red_survival_reward_scales_with_the_share_of_active_reds():
    env, (_, rew, term, _, _) = run_case(
        {"blue_0": (0.0, 0.0), "red_0": (0.8, 0.0), "red_1": (-0.8, 0.0)}, n_blue=1, n_red=2,
        red_survival_reward=0.2)
    assert not any(term.values()) and rew == {"blue_0": 0.0, "red_0": pytest.approx(0.2), "red_1": pytest.approx(0.2)}
    # one red tagged on this step: -1 for the tag, survival for the half still active
    _, (_, rew, _, _, infos) = run_case(
        {"blue_0": (0.5, 0.0), "red_0": (0.66, 0.0), "red_1": (0.0, 0.85)}, n_blue=1, n_red=2,
        red_survival_reward=0.2, actions=TOWARDS)
    assert infos["blue_0"]["tags"] == 1 and rew["red_0"] == pytest.approx(-1.0 + 0.1) and rew["blue_0"] == 1.0
    # the time-limit loss: -10 plus the last step's survival
    _, (_, rew, term, _, _) = run_case(
        {"blue_0": (0.0, 0.0), "red_0": (0.8, 0.0)}, steps=4, n_blue=1, n_red=1, max_cycles=4,
        red_survival_reward=0.5)
    assert all(term.values()) and rew["red_0"] == pytest.approx(-9.5)


def test_reward_options_default_to_the_study_and_reject_a_win_paying_less_than_a_loss():
    cfg = DefenceConfig()
    assert (cfg.exit_penalty, cfg.red_survival_reward) == (0.0, 0.0)
    with pytest.raises(ValueError, match="red_survival_reward"):
        DefenceConfig(red_survival_reward=1.0)  # 30 steps x 1 - 10 >= +10
    DefenceConfig(red_survival_reward=0.6)  # 18 - 10 < 10: allowed
    with pytest.raises(ValueError, match="exit_penalty must be >= 0"):
        DefenceConfig(exit_penalty=-1.0)


def test_pursuit_shaping_pays_gamma_phi_next_minus_phi_for_blue():
    # Nobody moves (zero actions; red's scripted driver is not involved in the raw env): phi is unchanged,
    # so blue's shaping is (gamma - 1) * phi with phi = -(distance of each red to its nearest blue).
    pos = {"blue_0": (0.0, 0.0), "blue_1": (-0.19, 0.0), "red_0": (0.8, 0.0), "red_1": (0.0, -0.9)}
    _, (_, base, _, _, _) = run_case(pos, n_blue=2, n_red=2)
    _, (_, rew, term, _, _) = run_case(pos, n_blue=2, n_red=2, blue_pursuit_shaping=2.0, shaping_gamma=0.9)
    phi = -(0.8 + 0.9)
    assert not any(term.values())
    assert rew["blue_0"] == rew["blue_1"] == pytest.approx(base["blue_0"] + 2.0 * (0.9 - 1.0) * phi, abs=1e-5)
    assert rew["red_0"] == base["red_0"]  # red's shaping is off


def test_approach_shaping_telescopes_to_minus_phi_of_the_first_state_with_gamma_one():
    # Red flies in and wins: phi(terminal) = 0, so the summed shaping is -phi(s0) = the closest red's radius.
    pos = {"blue_0": (0.0, 0.6), "red_0": (-0.5, 0.0), "red_1": (0.0, -0.9)}
    towards = {"red_0": np.array([1.0, 0.0, 0.0], dtype=np.float32)}
    env = quiet(n_blue=1, n_red=2, red_approach_shaping=1.5, shaping_gamma=1.0)
    plain = quiet(n_blue=1, n_red=2)
    total, total_plain = 0.0, 0.0
    for e in (env, plain):
        e.reset(seed=0, options={"positions": pos})
    for _ in range(30):
        acts = {**zero_actions(env), **towards}
        _, rew, term, _, infos = env.step(acts)
        _, rew_plain, _, _, _ = plain.step(acts)
        total += rew["red_0"]
        total_plain += rew_plain["red_0"]
        if all(term.values()):
            break
    assert infos["red_0"]["outcome"] == "red_win"
    assert total == pytest.approx(total_plain + 1.5 * 0.5, abs=1e-4)


def test_shaping_options_default_to_the_study_and_reject_bad_values():
    cfg = DefenceConfig()
    assert (cfg.blue_pursuit_shaping, cfg.red_approach_shaping, cfg.shaping_gamma) == (0.0, 0.0, 0.99)
    with pytest.raises(ValueError, match="blue_pursuit_shaping must be >= 0"):
        DefenceConfig(blue_pursuit_shaping=-0.5)
    with pytest.raises(ValueError, match="shaping_gamma must be in"):
        DefenceConfig(shaping_gamma=0.0)


def test_sort_opponents_orders_slots_by_observed_distance_and_changes_nothing_else():
    envs = [make_defence_vec_env(n_envs=8, n_blue=3, n_red=2, seed=3, sort_opponents=flag) for flag in (False, True)]
    assert not envs[0].config.sort_opponents and envs[1].config.sort_opponents
    lay = envs[0].core.layout
    obs = [e.reset() for e in envs]
    is_blue = np.tile(np.arange(5) < 3, 8)
    n_inactive_seen = 0
    for _ in range(12):
        plain, sorted_ = obs
        rest = np.ones(plain.shape[1], bool)
        rest[lay.opponents] = False
        np.testing.assert_array_equal(plain[:, rest], sorted_[:, rest])
        a = plain[:, lay.opponents].reshape(len(plain), lay.n_slots, OTHER_FEATURES)
        b = sorted_[:, lay.opponents].reshape(len(plain), lay.n_slots, OTHER_FEATURES)
        # The same slots, reordered: nearest first, status-0 slots (disabled, unseen, empty) last.
        np.testing.assert_allclose(np.sort(a.reshape(len(a), -1), axis=1), np.sort(b.reshape(len(b), -1), axis=1))
        key = np.where(b[..., 4] > 0.5, np.hypot(b[..., 0], b[..., 1]), np.inf)
        assert (key[:, 1:] >= key[:, :-1]).all()
        n_inactive_seen += int((a[..., 4] < 0.5).sum())
        actions = np.empty((len(plain), 3), np.float32)
        actions[is_blue] = scripted_blue(plain[is_blue], envs[0].config)
        actions[~is_blue] = scripted_red(plain[~is_blue], envs[0].config)
        obs = [e.step(actions)[0] for e in envs]
        # The scripted policies ignore slot order, so both copies of the game stay identical.
        np.testing.assert_array_equal(envs[0].core.pos, envs[1].core.pos)
    assert n_inactive_seen > 0  # the status-last rule was exercised (empty, unseen or disabled slots)
    with pytest.raises(TypeError, match="sort_opponents must be a bool"):
        DefenceConfig(sort_opponents="yes")
