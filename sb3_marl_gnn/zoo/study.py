"""Study files: set-ups x crossed factors x seeds, and the evaluation protocol (docs/study.md, "Study files").

A study file (``zoo_configs/studies/*.yml``, read with the budgeted safe YAML loader) names its set-ups, the factors
to cross (at least ``critic``), the seeds and the evaluation protocol::

    name: seed_study
    seeds: 10                         # 0..9, or a list of ints
    protocol: {n_evaluations: 20, eval_games: 100, final_games: 1000, absolute_factor: 10}
    factors:
      critic: [GnnCriticPolicy, MlpCriticPolicy]
    setups:
      1v1_maddpg:
        env: Defence-1v1-v0
        algo: maddpg
        games: 5000                   # training budget in games
        learning_teams: [blue, red]
        params: {n_steps: 1}          # -params items (strings parsed as -params parses them)
        env_kwargs: {max_cycles: 30}  # --env-kwargs items

Every key is checked, and a typo names the closest valid key (as the zoo's configs,
:func:`sb3_marl_gnn.zoo.hyperparams.check_keys`). :func:`expand` turns a study into :class:`RunSpec` s,
one per set-up x critic x other factors x seed, each of which is one ``zoo train`` run.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import math
import pathlib
from typing import Any

import yaml

from ..common.safe_yaml import load_yaml_file
from .registry import ALGOS, parse_env_id

#: Top-level keys of a study file.
STUDY_KEYS = ("name", "description", "seeds", "protocol", "factors", "setups", "quick", "templates")
#: ``templates`` holds YAML anchors (``&name``) for the set-ups to merge (``<<: *name``); it is not read.
#: Keys of a set-up.
SETUP_KEYS = ("env", "algo", "config", "block", "params", "env_kwargs", "learning_teams", "opponent", "games",
              "seeds", "factors", "description")
#: Keys of a factor value given as a named bundle (``recipe: {params: ..., env_kwargs: ...}``).
BUNDLE_KEYS = ("params", "env_kwargs", "description")
#: Keys of the ``quick`` section (``--quick``: a smoke test of the whole study).
QUICK_KEYS = ("games", "seeds", "protocol", "params", "env_kwargs")
#: The critic factor's values (policy aliases every algorithm of the zoo offers).
CRITICS = ("GnnCriticPolicy", "MlpCriticPolicy")
TEAMS = ("blue", "red")
#: Upper bounds on what a study file may ask for (sizes are bounded: docs/design.md, "Data names nothing
#: dangerous").
MAX_SEEDS = 1000
MAX_RUNS = 10_000
MAX_GAMES = 10_000_000


@dataclasses.dataclass(frozen=True)
class Protocol:
    """The evaluation protocol of every run (docs/study.md, "Evaluation protocol").

    Attributes:
        n_evaluations: interim evaluations, evenly spaced in training games (at ``k * games / K``, k = 1..K);
            the protocol of Gorsane et al. (2022) asks for at least 20.
        eval_games: games per interim evaluation, per team and opponent; the same games (seed
            ``eval_seed``) at every point and in every run of a set-up.
        final_games: games of the final evaluation (seed ``eval_seed + 1_000_003``).
        absolute_factor: the absolute metric re-evaluates each team's best interim policy on
            ``absolute_factor * eval_games`` fresh games (seed ``eval_seed + 2_000_006``).
        n_eval_envs: game copies of the evaluation env.
        eval_seed: seed of the interim evaluation games.
        checkpoints: exact-resume checkpoints per run (evenly spaced over the timestep bound).
    """

    n_evaluations: int = 20
    eval_games: int = 100
    final_games: int = 1000
    absolute_factor: int = 10
    n_eval_envs: int = 20
    eval_seed: int = 1_000_000
    checkpoints: int = 10

    @property
    def final_seed(self) -> int:
        return self.eval_seed + 1_000_003

    @property
    def absolute_seed(self) -> int:
        return self.eval_seed + 2_000_006


PROTOCOL_KEYS = tuple(f.name for f in dataclasses.fields(Protocol))


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a study: everything a worker needs, as plain data (it travels to pool / Ray workers).

    Attributes:
        study, setup, env_id, algo, critic, variant, seed, run_id: the results columns of this run
            (``variant`` is ``key=value;key=value`` or ``""``; ``run_id`` is
            ``<setup>/<critic>/<variant or default>/seed_<seed>``).
        conf_file: the config file (``-conf``), absolute.
        params: ``-params`` overrides ``{key: value}`` (strings are parsed as ``-params`` parses them).
        env_kwargs: ``--env-kwargs`` overrides.
        games: the training budget in games.
        protocol: the evaluation protocol.
        run_dir: the run's own log folder (``-f``), absolute.
    """

    study: str
    setup: str
    env_id: str
    algo: str
    critic: str
    variant: str
    seed: int
    run_id: str
    conf_file: str
    params: dict[str, Any]
    env_kwargs: dict[str, Any]
    games: int
    protocol: Protocol
    run_dir: str


@dataclasses.dataclass(frozen=True)
class Study:
    """A parsed study file."""

    name: str
    path: str
    seeds: tuple[int, ...]
    protocol: Protocol
    setups: dict[str, dict[str, Any]]
    factors: dict[str, Any]
    quick: dict[str, Any]


def _check_keys(data: dict[str, Any], valid: tuple[str, ...], where: str) -> None:
    """Refuse keys not in ``valid``, naming the closest valid key."""
    for key in data:
        if key not in valid:
            close = difflib.get_close_matches(str(key), valid, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{where}: unknown key {key!r}{hint} Valid keys: {', '.join(valid)}")


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a mapping of key: value, got {value!r}")
    for key in value:
        if not isinstance(key, str):
            raise ValueError(f"{where}: keys must be strings, got {key!r}")
    return dict(value)


def _positive_int(value: Any, where: str, minimum: int = 1, maximum: int | None = None) -> int:
    if isinstance(value, float) and value.is_integer():
        value = int(value)  # YAML reads 1e4 as a float
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum or (maximum and value > maximum):
        bound = f" and <= {maximum}" if maximum else ""
        raise ValueError(f"{where} must be an int >= {minimum}{bound}, got {value!r}")
    return value


def parse_protocol(data: Any, where: str = "protocol", base: Protocol | None = None) -> Protocol:
    """A :class:`Protocol` from a mapping (missing keys keep ``base``'s values).

    Raises:
        ValueError: for an unknown key (naming the closest) or a value that is not a positive int.
    """
    data = _mapping(data, where)
    _check_keys(data, PROTOCOL_KEYS, where)
    values = {}
    for key, value in data.items():
        values[key] = _positive_int(value, f"{where}.{key}", minimum=0 if key == "eval_seed" else 1,
                                    maximum=2**31 - 1 if key == "eval_seed" else MAX_GAMES)
    return dataclasses.replace(base or Protocol(), **values)


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return tuple(range(_positive_int(value, where, maximum=MAX_SEEDS)))
    if isinstance(value, list) and value and len(value) <= MAX_SEEDS:
        seeds = tuple(_positive_int(s, f"{where} item", minimum=0, maximum=2**31 - 1) for s in value)
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"{where} lists a seed twice: {list(seeds)}")
        return seeds
    raise ValueError(f"{where} must be a number of seeds (0..N-1) or a list of ints, got {value!r}")


def _check_factors(factors: Any, where: str) -> dict[str, Any]:
    factors = _mapping(factors, where)
    for name, values in factors.items():
        fwhere = f"{where}.{name}"
        if name == "critic":
            if not isinstance(values, list) or not values:
                raise ValueError(f"{fwhere} must be a list of critics, e.g. [GnnCriticPolicy, MlpCriticPolicy]")
            for critic in values:
                if critic not in CRITICS:
                    close = difflib.get_close_matches(str(critic), CRITICS, n=1)
                    hint = f"; did you mean {close[0]!r}?" if close else ""
                    raise ValueError(f"{fwhere}: unknown critic {critic!r}{hint} Valid: {', '.join(CRITICS)}")
        elif isinstance(values, list):
            if not values:
                raise ValueError(f"{fwhere} has no values")
            if name in ("policy", "learning_teams", "callback", "n_timesteps"):
                raise ValueError(f"{fwhere}: {name!r} cannot be crossed (use the critic factor for the policy, "
                                 "the set-ups for the teams and their games for the budget)")
        elif isinstance(values, dict):
            if not values:
                raise ValueError(f"{fwhere} has no values")
            for label, bundle in values.items():
                bundle = _mapping(bundle, f"{fwhere}.{label}")
                _check_keys(bundle, BUNDLE_KEYS, f"{fwhere}.{label}")
                _mapping(bundle.get("params"), f"{fwhere}.{label}.params")
                _mapping(bundle.get("env_kwargs"), f"{fwhere}.{label}.env_kwargs")
        else:
            raise ValueError(f"{fwhere} must be a list of values of the config key {name!r}, or a mapping of "
                             f"named bundles {{label: {{params: ..., env_kwargs: ...}}}}, got {values!r}")
        if len(values) != len({str(v) for v in values}):
            raise ValueError(f"{fwhere} lists a value twice: {values!r}")
    return factors


def _check_setup(name: Any, setup: Any, where: str, study_dir: pathlib.Path) -> dict[str, Any]:
    if not isinstance(name, str) or not name or any(c in name for c in "/\\;=") or name.startswith("."):
        raise ValueError(f"{where}: a set-up name is a non-empty string without / \\ ; = (a folder name), got "
                         f"{name!r}")
    setup = _mapping(setup, where)
    _check_keys(setup, SETUP_KEYS, where)
    for key in ("env", "algo", "games"):
        if key not in setup:
            raise ValueError(f"{where}: missing key {key!r} (every set-up names env, algo and games)")
    parse_env_id(setup["env"])
    if not isinstance(setup["algo"], str) or setup["algo"].lower() not in ALGOS:
        raise ValueError(f"{where}.algo: unknown algorithm {setup['algo']!r}; the zoo knows {', '.join(ALGOS)}")
    setup["algo"] = setup["algo"].lower()
    setup["games"] = _positive_int(setup["games"], f"{where}.games", maximum=MAX_GAMES)
    if "config" in setup and "block" in setup:
        raise ValueError(f"{where}: give config (a file) or block (the keys inline), not both")
    if "config" in setup:
        if not isinstance(setup["config"], str):
            raise ValueError(f"{where}.config must be a path to a zoo config file, got {setup['config']!r}")
        path = pathlib.Path(setup["config"])
        if not path.is_absolute():
            # Relative to the study file's folder first, then to the working directory.
            path = study_dir / path if (study_dir / path).is_file() else pathlib.Path.cwd() / path
        if not path.is_file():
            raise ValueError(f"{where}.config: file {setup['config']!r} not found (relative paths are read from "
                             f"{study_dir} or the working directory)")
        setup["config"] = str(path.resolve())
    if "block" in setup:
        setup["block"] = _mapping(setup["block"], f"{where}.block")
    for key in ("params", "env_kwargs"):
        setup[key] = _mapping(setup.get(key), f"{where}.{key}")
    for key in ("learning_teams", "opponent", "policy", "callback", "n_timesteps"):
        if key in setup["params"]:
            raise ValueError(f"{where}.params: set {key!r} "
                             + ("as the set-up's own key" if key in ("learning_teams", "opponent") else
                                "through the critic factor" if key == "policy" else
                                "through the games budget" if key == "n_timesteps" else
                                "in a config file (the study adds its evaluation callback)"))
    if "learning_teams" in setup:
        teams = setup["learning_teams"]
        if isinstance(teams, str):
            teams = [teams]
        if not isinstance(teams, list) or not teams or any(t not in TEAMS for t in teams) or \
                len(set(teams)) != len(teams):
            raise ValueError(f"{where}.learning_teams must be a list of teams from {list(TEAMS)}, got "
                             f"{setup['learning_teams']!r}")
        setup["learning_teams"] = [t for t in TEAMS if t in teams]
    if "opponent" in setup and not isinstance(setup["opponent"], str):
        raise ValueError(f"{where}.opponent must be a string (heuristic, passive or a model path), got "
                         f"{setup['opponent']!r}")
    if "normalize" in setup["params"]:
        raise ValueError(f"{where}.params: normalize is not supported by studies yet (the best interim policies "
                         "would need their statistics); remove it")
    setup["factors"] = _check_factors(setup.get("factors"), f"{where}.factors")
    if "seeds" in setup:
        setup["seeds"] = _seeds(setup["seeds"], f"{where}.seeds")
    return setup


def load_study(path: str | pathlib.Path) -> Study:
    """Read and check a study file.

    Raises:
        ValueError: for a missing file, unknown keys (naming the closest), or bad values.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"study file {str(path)!r} not found; see zoo_configs/studies/seed_study.yml")
    # The budgeted safe loader, as for config files: a study file may come from anyone (alias bombs refused).
    return parse_study(load_yaml_file(path), path)


def parse_study(data: Any, path: str | pathlib.Path = "<study>") -> Study:
    """Check a study's data (see the module docstring) and return it as a :class:`Study`.

    Raises:
        ValueError: for unknown keys (naming the closest valid key) or bad values.
    """
    where = str(path)
    data = _mapping(data, where)
    _check_keys(data, STUDY_KEYS, where)
    for key in ("name", "setups"):
        if key not in data:
            raise ValueError(f"{where}: missing key {key!r}")
    name = data["name"]
    if not isinstance(name, str) or not name or any(c in name for c in "/\\") or name.startswith("."):
        raise ValueError(f"{where}.name must be a folder name (no / or \\), got {name!r}")
    study_dir = pathlib.Path(path).resolve().parent
    setups_data = _mapping(data["setups"], f"{where}.setups")
    if not setups_data:
        raise ValueError(f"{where}.setups is empty: name at least one set-up")
    setups = {n: _check_setup(n, s, f"{where}.setups.{n}", study_dir) for n, s in setups_data.items()}
    quick = _mapping(data.get("quick"), f"{where}.quick")
    _check_keys(quick, QUICK_KEYS, f"{where}.quick")
    return Study(name=name, path=where, seeds=_seeds(data.get("seeds", 1), f"{where}.seeds"),
                 protocol=parse_protocol(data.get("protocol"), f"{where}.protocol"), setups=setups,
                 factors=_check_factors(data.get("factors"), f"{where}.factors"), quick=quick)


def quick_study(study: Study) -> Study:
    """The ``--quick`` version: the ``quick`` section's budget, seeds, protocol and overrides applied.

    Without a ``quick`` section: 32 games per run, 1 seed, 2 interim evaluations of 8 games, a final
    evaluation of 16 games, absolute factor 2, 4 evaluation copies. The name gets ``_quick`` so the
    results never mix with the real study's.
    """
    quick = study.quick
    games = _positive_int(quick.get("games", 32), f"{study.path}.quick.games", maximum=MAX_GAMES)
    protocol = parse_protocol(quick.get("protocol", {}), f"{study.path}.quick.protocol",
                              base=Protocol(n_evaluations=2, eval_games=8, final_games=16, absolute_factor=2,
                                            n_eval_envs=4, eval_seed=study.protocol.eval_seed, checkpoints=2))
    params = _mapping(quick.get("params"), f"{study.path}.quick.params")
    env_kwargs = _mapping(quick.get("env_kwargs"), f"{study.path}.quick.env_kwargs")
    setups = {}
    for name, setup in study.setups.items():
        setups[name] = {**{k: v for k, v in setup.items() if k != "seeds"}, "games": games,
                        "params": {**setup["params"], **params}, "env_kwargs": {**setup["env_kwargs"], **env_kwargs}}
    seeds = _seeds(quick.get("seeds", 1), f"{study.path}.quick.seeds")
    return dataclasses.replace(study, name=study.name + "_quick", seeds=seeds, protocol=protocol, setups=setups)


def _label(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    return str(value).replace(" ", "")


def expand(study: Study, log_folder: str | pathlib.Path, seeds: int | None = None) -> list[RunSpec]:
    """All runs of a study: set-ups (file order) x critic x other factors (file order) x seeds.

    A set-up's own ``factors`` are crossed after (or replace) the study's. A factor over a config key sets
    that ``-params`` key (``env_kwargs.<field>`` sets a game field); a factor of named bundles applies the
    bundle's ``params`` / ``env_kwargs``; the ``critic`` factor sets ``policy`` last.

    Args:
        study: the parsed study.
        log_folder: the ``-f`` folder; runs go to ``<log_folder>/studies/<name>/runs/<run_id>/``.
        seeds: ``--seeds N`` (seeds 0..N-1) instead of the file's (and the set-ups' own ``seeds``).

    Returns:
        The runs, in a fixed order.

    Raises:
        ValueError: if the study has more than :data:`MAX_RUNS` runs.
    """
    from .hyperparams import config_path

    forced = tuple(range(_positive_int(seeds, "--seeds", maximum=MAX_SEEDS))) if seeds is not None else None

    def seeds_of(setup: dict[str, Any]) -> tuple[int, ...]:
        return forced if forced is not None else setup.get("seeds", study.seeds)

    study_dir = (pathlib.Path(log_folder) / "studies" / study.name).resolve()
    n_runs = 0
    for setup in study.setups.values():
        factors = {**study.factors, **setup["factors"]}
        n_runs += math.prod(len(v) for v in factors.values()) * len(seeds_of(setup))
    if n_runs > MAX_RUNS:
        raise ValueError(f"{study.path}: {n_runs} runs, more than the {MAX_RUNS} a study may hold")
    runs = []
    for setup_name, setup in study.setups.items():
        factors = {**study.factors, **setup["factors"]}
        critics = factors.get("critic") or [None]
        others = [(k, v) for k, v in factors.items() if k != "critic"]
        if "block" in setup:
            conf = study_dir / "configs" / f"{setup_name}.yml"
            conf_file = str(conf)  # written by the driver (write_inline_configs) before the runs start
        else:
            conf_file = str(config_path(setup["algo"], setup.get("config")).resolve())
        choices = [list(v.items()) if isinstance(v, dict) else [(_label(x), x) for x in v] for _, v in others]
        for critic in critics:
            for combo in itertools.product(*choices) if others else [()]:
                params = dict(setup["params"])
                env_kwargs = dict(setup["env_kwargs"])
                labels = []
                for (key, values), (label, value) in zip(others, combo):
                    labels.append(f"{key}={label}")
                    if isinstance(values, dict):
                        params.update(value.get("params") or {})
                        env_kwargs.update(value.get("env_kwargs") or {})
                    elif key.startswith("env_kwargs."):
                        env_kwargs[key[len("env_kwargs."):]] = value
                    else:
                        params[key] = value
                if "learning_teams" in setup:
                    params["learning_teams"] = list(setup["learning_teams"])
                if "opponent" in setup:
                    params["opponent"] = setup["opponent"]
                if critic is not None:
                    params["policy"] = critic
                variant = ";".join(labels)
                critic_name = critic or "config"
                for seed in seeds_of(setup):
                    run_id = f"{setup_name}/{critic_name}/{variant or 'default'}/seed_{seed}"
                    runs.append(RunSpec(study=study.name, setup=setup_name, env_id=setup["env"], algo=setup["algo"],
                                        critic=critic_name, variant=variant, seed=int(seed), run_id=run_id,
                                        conf_file=conf_file, params=params, env_kwargs=env_kwargs,
                                        games=setup["games"], protocol=study.protocol,
                                        run_dir=str(study_dir / "runs" / run_id)))
    return runs


def write_inline_configs(study: Study, log_folder: str | pathlib.Path) -> list[pathlib.Path]:
    """Write each inline ``block`` set-up as ``<study dir>/configs/<setup>.yml`` (its ``-conf`` file)."""
    out = []
    folder = pathlib.Path(log_folder) / "studies" / study.name / "configs"
    for name, setup in study.setups.items():
        if "block" in setup:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{name}.yml"
            text = yaml.safe_dump({setup["env"]: setup["block"]}, sort_keys=True)
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                path.write_text(text, encoding="utf-8")
            out.append(path)
    return out
