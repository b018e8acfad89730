"""Every shipped config block trains with its own values through ``zoo train``; only ``n_timesteps`` is shrunk.

One block per config file runs in the default suite (the block the file is for, ``Defence-1v1-v0`` for the
three-size files), and the mpe2 blocks of ``maddpg.yml`` and ``mappo.yml``; the other blocks run in the slow
suite. A missing algorithm is a failure, not a skip.
"""

from __future__ import annotations

import pathlib

import pytest

from sb3_marl_gnn.zoo import hyperparams as hp
from sb3_marl_gnn.zoo.cli import main
from sb3_marl_gnn.zoo.registry import MPE2_ENV_IDS, get_algo_class, parse_env_id

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "zoo_configs"
#: The three-size files of each algorithm.
MAIN = {"maddpg.yml": "maddpg", "maddpgv2.yml": "maddpgv2", "mappo.yml": "mappo"}
#: Files for one set-up (used with -conf): file -> (algorithm, env id).
EXTRA = {"learning_3v3.yml": ("maddpg", "Defence-3v3-v0"), "maddpg_3v3_blue.yml": ("maddpg", "Defence-3v3-v0"),
         "maddpg_3v3_red.yml": ("maddpg", "Defence-3v3-v0"), "mappo_3v3_blue.yml": ("mappo", "Defence-3v3-v0"),
         "mappo_3v3_red.yml": ("mappo", "Defence-3v3-v0"), "mappo_3v3_entity.yml": ("mappo", "Defence-3v3-v0"),
         "mappo_curriculum_entity.yml": ("mappo", "Defence-3v3-v0"),
         "mappo_entity_both.yml": ("mappo", "Defence-3v3-v0")}


def _cases() -> list:
    cases = []
    for file, algo in MAIN.items():
        for env_id in ("Defence-1v1-v0", "Defence-2v2-v0", "Defence-3v3-v0"):
            marks = () if env_id == "Defence-1v1-v0" else (pytest.mark.slow,)
            cases.append(pytest.param(file, algo, env_id, marks=marks, id=f"{file}-{env_id}"))
    cases += [pytest.param(file, algo, env_id, id=file) for file, (algo, env_id) in EXTRA.items()]
    cases += [pytest.param(file, MAIN[file], env_id, id=f"{file}-{env_id}") for file in ("maddpg.yml", "mappo.yml")
              for env_id in MPE2_ENV_IDS]
    return cases


#: Agents per copy of the mpe2 games at their defaults (docs/pettingzoo_games.md).
MPE2_AGENTS = {"mpe2-simple_spread_v4": 3, "mpe2-simple_tag_v4": 4}


def agents_of(env_id: str) -> int:
    """VecEnv rows per game copy of an env id."""
    if env_id in MPE2_AGENTS:
        return MPE2_AGENTS[env_id]
    spec = parse_env_id(env_id)
    return spec.n_blue + spec.n_red


def test_every_shipped_file_is_covered():
    assert sorted(p.name for p in CONFIGS.glob("*.yml")) == sorted([*MAIN, *EXTRA])


def shrunk_timesteps(block: dict, algo: str, env_id: str) -> int:
    """The fewest timesteps that include gradient steps with the block's own values.

    MAPPO: one rollout (``n_steps`` x ``n_envs`` copies x drones); MADDPG(v2): ``learning_starts`` and two more
    game steps of every row.
    """
    rows = int(block["n_envs"]) * agents_of(env_id)
    if algo == "mappo":
        return int(block["n_steps"]) * rows
    return int(block["learning_starts"]) + 2 * rows


@pytest.mark.parametrize("file, algo, env_id", _cases())
def test_config_trains(file, algo, env_id, tmp_path):
    cls = get_algo_class(algo)  # raises (fails the test) if the algorithm is missing
    block = hp.block_for_env(hp.load_config_file(CONFIGS / file), env_id)
    n_timesteps = shrunk_timesteps(block, algo, env_id)
    assert n_timesteps < int(block["n_timesteps"])
    summary = main(["train", "--algo", algo, "--env", env_id, "-conf", str(CONFIGS / file), "-n", str(n_timesteps),
                    "-f", str(tmp_path), "--seed", "0", "--eval-freq", "-1", "--table-episodes", "0", "--no-plot",
                    "--verbose", "0"])
    model = summary["model"]
    assert type(model) is cls and model.num_timesteps >= n_timesteps
    # (a size curriculum's short run ends in its first stage: its rows are that size's)
    drones = sum(model._team_sizes.values()) if "size_curriculum" in block else agents_of(env_id)
    assert model.n_envs == int(block["n_envs"]) * drones
    for key in ("learning_starts", "batch_size", "n_steps", "gamma", "buffer_size"):
        if key in block and hasattr(model, key):  # the shipped value reached the model
            assert getattr(model, key) == block[key], key
    assert model._n_updates > 0, "the config trained no gradient step"
