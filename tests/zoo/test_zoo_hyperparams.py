"""Config files, key checking, schedules, import allow-list, env ids and the algorithm registry."""

from __future__ import annotations

import pathlib

import pytest
import yaml
from stable_baselines3.common.utils import LinearSchedule

from sb3_marl_gnn import MADDPG
from sb3_marl_gnn.zoo import hyperparams as hp
from sb3_marl_gnn.zoo.registry import ALGOS, get_algo_class, make_env, parse_env_id

CONFIGS = pathlib.Path(__file__).resolve().parents[2] / "zoo_configs"


#: Config files beyond one per algorithm (used with -conf), and the algorithm each is for.
EXTRA_CONFIGS = {"learning_3v3": "maddpg", "maddpg_3v3_blue": "maddpg", "maddpg_3v3_red": "maddpg",
                 "mappo_3v3_blue": "mappo", "mappo_3v3_red": "mappo", "mappo_3v3_entity": "mappo",
                 "mappo_curriculum_entity": "mappo", "mappo_entity_both": "mappo"}


def test_every_algorithm_ships_a_config():
    assert sorted(p.stem for p in CONFIGS.glob("*.yml")) == sorted([*ALGOS, *EXTRA_CONFIGS])


@pytest.mark.parametrize("stem", sorted(EXTRA_CONFIGS))
def test_extra_config_keys_are_constructor_names(stem):
    cls = get_algo_class(EXTRA_CONFIGS[stem])
    names = set(hp.constructor_keys(cls)) | set(hp.ZOO_KEYS)
    for env_id, block in hp.load_config_file(CONFIGS / f"{stem}.yml").items():
        assert set(block) <= names, (env_id, set(block) - names)
        hp.prepare_block(block, cls, where=env_id)


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_config_keys_are_constructor_names(algo):
    """Every key of every block is an argument of the algorithm's constructor or a zoo key."""
    cls = get_algo_class(algo)
    data = hp.load_config_file(CONFIGS / f"{algo}.yml")
    assert {"Defence-1v1-v0", "Defence-2v2-v0", "Defence-3v3-v0"} <= set(data)
    names = set(hp.constructor_keys(cls)) | set(hp.ZOO_KEYS)
    for env_id, block in data.items():
        assert set(block) <= names, (env_id, set(block) - names)
        hp.prepare_block(block, cls, where=env_id)  # values convert without error


def test_study_values_in_maddpg_config():
    data = hp.load_config_file(CONFIGS / "maddpg.yml")
    study = (5e-4, 0.01, 0.99, 128)
    default = data["default"]
    assert (default["learning_rate"], default["tau"], default["gamma"], default["batch_size"],
            default["buffer_size"], default["policy"]) == (*study, 10_000, "GnnCriticPolicy")
    # The both-teams blocks keep the study's optimiser values and change what finding 7 measured better.
    block = hp.block_for_env(data, "Defence-3v3-v0")
    assert (block["learning_rate"], block["tau"], block["gamma"], block["batch_size"]) == study
    assert (block["buffer_size"], block["n_steps"], block["updates_per_game_step"]) == (100_000, 3, 0.25)
    assert block["learning_teams"] == ["blue", "red"]


def test_block_merges_default_and_refuses_missing():
    data = {"default": {"gamma": 0.9, "tau": 0.1}, "Defence-1v1-v0": {"tau": 0.5}}
    assert hp.block_for_env(data, "Defence-1v1-v0") == {"gamma": 0.9, "tau": 0.5}
    assert hp.block_for_env(data, "Defence-4v2-v0") == {"gamma": 0.9, "tau": 0.1}
    with pytest.raises(ValueError, match="no block"):
        hp.block_for_env({"Defence-1v1-v0": {}}, "Defence-2v2-v0")


def test_typo_names_closest_key_and_cli_only_keys_refused():
    with pytest.raises(ValueError, match="did you mean 'learning_rate'"):
        hp.check_keys({"learnig_rate": 1e-3}, MADDPG)
    with pytest.raises(ValueError, match="did you mean 'n_timesteps'"):
        hp.check_keys({"n_timestep": 10}, MADDPG)
    with pytest.raises(ValueError, match="--seed"):
        hp.check_keys({"seed": 3}, MADDPG)


def test_lin_schedule_and_integer_counts():
    block = hp.prepare_block({"learning_rate": "lin_1e-3", "n_timesteps": 1e4, "n_envs": 4}, MADDPG)
    lr = block["learning_rate"]
    assert isinstance(lr, LinearSchedule)
    assert lr(1.0) == pytest.approx(1e-3) and lr(0.5) == pytest.approx(5e-4) and lr(0.0) == pytest.approx(0.0)
    assert block["n_timesteps"] == 10_000 and isinstance(block["n_timesteps"], int)
    assert hp.prepare_block({"train_freq": [2, "step"]}, MADDPG)["train_freq"] == (2, "step")
    assert hp.to_yaml_data(lr) == "lin_0.001"
    with pytest.raises(ValueError, match="lin_"):
        hp.to_schedule("lin_fast")
    with pytest.raises(ValueError, match="n_envs"):
        hp.prepare_block({"n_envs": 0}, MADDPG)


def test_policy_kwargs_string_goes_through_the_safe_parser(tmp_path):
    block = hp.prepare_block({"policy_kwargs": "dict(net_arch=[8, 8])"}, MADDPG)
    assert block["policy_kwargs"] == {"net_arch": [8, 8]}
    sentinel = tmp_path / "s"
    with pytest.raises(ValueError):
        hp.prepare_block({"policy_kwargs": f"__import__('os').system('touch {sentinel}')"}, MADDPG)
    assert not sentinel.exists()


def test_cli_key_values():
    parsed = hp.parse_key_values(["learning_rate:1e-3", "opponent:heuristic", "learning_teams:['blue']",
                                  "opponent_path:logs/x.zip", "policy_kwargs:dict(net_arch=[4])"], "-params")
    assert parsed == {"learning_rate": 1e-3, "opponent": "heuristic", "learning_teams": ["blue"],
                      "opponent_path": "logs/x.zip", "policy_kwargs": {"net_arch": [4]}}
    with pytest.raises(ValueError, match="key:value"):
        hp.parse_key_values(["gamma=0.9"], "-params")
    with pytest.raises(ValueError):
        hp.parse_key_values(["x:__import__('os').getcwd()"], "-params")


def test_import_paths_are_allow_listed():
    from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

    cbs = hp.make_callbacks([{"stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes": {"max_episodes": 3}}])
    assert isinstance(cbs[0], StopTrainingOnMaxEpisodes) and cbs[0].max_episodes == 3
    with pytest.raises(ValueError, match="--allow-import"):
        hp.resolve_object_class("os.system", "callback")
    # --allow-import widens which modules may be imported, never what kind of object may be named.
    with pytest.raises(ValueError, match="not a class"):
        hp.resolve_object_class("os.path.join", "callback", allow_import=True)
    assert hp.resolve_object_class("stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes", "callback",
                                   allow_import=True) is StopTrainingOnMaxEpisodes
    with pytest.raises(ValueError, match="does not exist"):
        hp.resolve_object_class("sb3_marl_gnn.no_such_module.Thing", "callback")


def test_env_ids_and_game_fields():
    assert (parse_env_id("Defence-5v2-v0").n_blue, parse_env_id("Defence-5v2-v0").n_red) == (5, 2)
    for bad in ("Defence-3v3-v1", "defence-1v1-v0", "Defence-0v1-v0", "CartPole-v1"):
        with pytest.raises(ValueError, match="Defence-<N>v<M>-v0"):
            parse_env_id(bad)
    env = make_env("Defence-2v1-v0", n_envs=3, seed=0, max_cycles=10, n_landmarks=2)
    assert env.num_envs == 9 and env.config.max_cycles == 10 and env.config.n_landmarks == 2
    with pytest.raises(ValueError, match="max_cycles"):  # the message lists the valid fields
        make_env("Defence-1v1-v0", n_envs=1, max_cycle=10)
    with pytest.raises(ValueError, match="fixed by the env id"):
        make_env("Defence-1v1-v0", n_envs=1, n_blue=2)


def test_registry_resolves_and_names_the_known_algorithms():
    assert get_algo_class("MADDPG") is MADDPG
    with pytest.raises(ValueError, match="knows maddpg, maddpgv2, mappo"):
        get_algo_class("ppo")


def test_shipped_yaml_is_safe_yaml():
    for path in CONFIGS.glob("*.yml"):
        text = path.read_text()
        assert "!!python" not in text
        assert isinstance(yaml.safe_load(text), dict)


def test_a_relative_zoo_configs_path_is_the_shipped_file_from_any_directory(tmp_path, monkeypatch):
    from sb3_marl_gnn.zoo.hyperparams import DEFAULT_CONFIG_DIR, config_path

    monkeypatch.chdir(tmp_path)
    assert config_path("maddpg", "zoo_configs/learning_3v3.yml") == DEFAULT_CONFIG_DIR / "learning_3v3.yml"
    # A file of the working directory comes first ...
    (tmp_path / "zoo_configs").mkdir()
    (tmp_path / "zoo_configs" / "learning_3v3.yml").write_text("default: {}\n")
    assert config_path("maddpg", "zoo_configs/learning_3v3.yml") == pathlib.Path("zoo_configs/learning_3v3.yml")
    # ... and a name that is neither there nor shipped is still an error naming it.
    with pytest.raises(ValueError, match="'zoo_configs/nope.yml' not found"):
        config_path("maddpg", "zoo_configs/nope.yml")


@pytest.mark.parametrize("algo,typo,closest", [("maddpg", "GnnCriticPolicyy", "GnnCriticPolicy"),
                                               ("maddpgv2", "MlpCritic", "MlpCriticPolicy"),
                                               ("mappo", "gnncriticpolicy", "GnnCriticPolicy")])
def test_unknown_policy_is_refused_with_the_keys_naming_the_closest(algo, typo, closest):
    cls = get_algo_class(algo)
    with pytest.raises(ValueError, match=rf"unknown policy '{typo}' for {cls.__name__}; did you mean '{closest}'\?"):
        hp.prepare_block({"policy": typo}, cls, where="my.yml")
    for name in cls.policy_aliases:  # every offered name passes
        assert hp.prepare_block({"policy": name}, cls)["policy"] == name
    with pytest.raises(ValueError, match="policy must be the name of a policy"):
        hp.prepare_block({"policy": 3}, cls)


@pytest.mark.parametrize("where", ["config", "override"])
def test_unknown_policy_fails_before_a_run_folder_is_made(tmp_path, where):
    from sb3_marl_gnn.zoo.cli import main

    logs = tmp_path / "logs"
    argv = ["train", "--algo", "maddpg", "-f", str(logs), "-n", "64"]
    if where == "config":
        block = {**hp.load_config_file(CONFIGS / "maddpg.yml")["default"], "policy": "GnnCriticPolicyy"}
        conf = tmp_path / "conf.yml"
        conf.write_text(yaml.safe_dump({"default": block}))
        argv += ["-conf", str(conf)]
    else:
        argv += ["-params", "policy:GnnCriticPolicyy"]
    with pytest.raises(ValueError, match="did you mean 'GnnCriticPolicy'"):
        main(argv)
    assert not logs.exists()  # neither the run folder nor <log-folder>/maddpg
