"""benchmarks/transfer_matrix.py reads every model against the scripted other team, also a model in which both
teams learnt (which would otherwise drive both teams and play itself). The script itself runs in
tests/test_benchmarks.py (``--quick``, slow suite)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from sb3_marl_gnn import MAPPO, evaluate_teams, make_defence_vec_env

ROOT = Path(__file__).resolve().parents[1]
SMALL = dict(actor="entity", entity_kwargs=dict(embed_dim=8, heads=2), net_arch=[16],
             critic_kwargs=dict(gnn_hidden=8, pool_hidden=8, head_hidden=8))


@pytest.fixture(scope="module")
def transfer_matrix():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec = importlib.util.spec_from_file_location("transfer_matrix_under_test",
                                                      ROOT / "benchmarks" / "transfer_matrix.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


@pytest.mark.parametrize("team", ["blue", "red"])
def test_a_both_teams_model_is_read_against_the_scripted_other_team(transfer_matrix, team):
    model = MAPPO("GnnCriticPolicy", make_defence_vec_env(n_envs=2, n_blue=2, n_red=2, seed=0), n_steps=8,
                  learning_teams=("blue", "red"), policy_kwargs=SMALL, seed=3)
    other = "red" if team == "blue" else "blue"
    got = transfer_matrix.win_rate(model, "2v2", episodes=12, n_envs=4, seed=5, team=team)
    env = make_defence_vec_env(n_envs=4, n_blue=2, n_red=2, seed=5)
    scripted = evaluate_teams({team: model, other: "heuristic"}, env, n_episodes=12)[team]["win_rate"]
    assert got == pytest.approx(scripted)
    if team == "blue":  # an untrained red wins no game either way, so only blue's rate tells the two apart
        env = make_defence_vec_env(n_envs=4, n_blue=2, n_red=2, seed=5)
        itself = evaluate_teams(model, env, n_episodes=12)["blue"]["win_rate"]
        assert got != pytest.approx(itself), "read against itself, not against the scripted red"
