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
    eval_sizes: [1v1, 2v2, 3v3, 3v5]  # optional: evaluate every run at these team sizes too (transfer)

Every key is checked, and a typo names the closest valid key (as the zoo's configs,
:func:`sb3_marl_gnn.zoo.hyperparams.check_keys`). :func:`expand` turns a study into :class:`RunSpec` s,
one per set-up x critic x other factors x seed, each of which is one ``zoo train`` run.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import pathlib
import re
from typing import Any

import yaml

from sb3_marl_gnn.checks import check_int
from sb3_marl_gnn.common.io.safe_yaml import load_yaml_file
from sb3_marl_gnn.zoo.registry import ALGOS, parse_env_id
from sb3_marl_gnn.zoo.study.results import TEAMS, RunIdentity

#: Top-level keys of a study file.
STUDY_KEYS = ("name", "description", "seeds", "protocol", "factors", "setups", "quick", "templates", "eval_sizes")
#: ``templates`` holds YAML anchors (``&name``) for the set-ups to merge (``<<: *name``); it is not read.
#: Keys of a set-up.
SETUP_KEYS = ("env", "algo", "config", "block", "params", "env_kwargs", "learning_teams", "opponent", "games",
              "seeds", "factors", "description", "eval_sizes", "full_games")
#: Keys of a factor value given as a named bundle (``recipe: {params: ..., env_kwargs: ...}``).
BUNDLE_KEYS = ("params", "env_kwargs", "description")
#: Keys of the ``quick`` section (``--quick``: a smoke test of the whole study).
QUICK_KEYS = ("games", "seeds", "protocol", "params", "env_kwargs")
#: The critic factor's values (policy aliases every algorithm of the zoo offers).
CRITICS = ("GnnCriticPolicy", "MlpCriticPolicy")
#: Upper bounds on what a study file may ask for (sizes are bounded: docs/design.md, "Data names nothing
#: dangerous").
MAX_SEEDS = 1000
MAX_RUNS = 10_000
MAX_GAMES = 10_000_000
#: Interim evaluations and checkpoints per run (each evaluation may save a model file, each checkpoint a model
#: and a replay buffer).
MAX_EVALUATIONS = 1000
MAX_CHECKPOINTS = 1000
#: Longest study, set-up, factor or label name (a run folder's path is made of them; file systems allow 255
#: bytes a component).
MAX_NAME = 64
#: Longest variant (``key=label;key=label``: one folder of the run's path).
MAX_VARIANT = 200
#: The characters of a name that becomes part of a path (docs/study.md, "Failures and damaged folders"): no
#: separator, no glob or shell character, no control byte; ``.``/``..`` and names starting with ``.`` or
#: ``-`` are refused too.
SLUG_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.+-")
#: Keys whose value names where a run writes; a study file may not set them (every file of a run goes to
#: its run folder). Matched on the key's last part, in the block, ``params`` and bundles at any depth.
#: Largest team of an evaluation size (``eval_sizes``: ``<N>v<M>`` with 1 <= N, M <= this); evaluating at a
#: size builds that game and plays it with every run's policies, so sizes are bounded as the zoo's are.
MAX_EVAL_TEAM = 8
#: An evaluation size: ``<N>v<M>``, N blue and M red drones (no sign, no leading zero).
EVAL_SIZE_PATTERN = re.compile(r"^([1-9][0-9]{0,2})v([1-9][0-9]{0,2})$")
#: Keys that differ between set-ups that are "the same set-up at another size" (docs/study.md, "Transfer
#: across team sizes"): who learns, who drives the others, the policy (the critic factor) and the timestep
#: bound (the budget is games); every other key of the block and ``params`` must be equal.
SIZE_FREE_KEYS = ("learning_teams", "opponent", "policy", "n_timesteps")
PATH_KEYS = ("save_path", "log_path", "best_model_save_path", "filename", "tensorboard_log", "log_dir",
             "log_folder", "state_dir", "video_folder", "path", "folder", "directory", "output", "save_dir")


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
        checkpoints: exact-resume checkpoints per run (evenly spaced over the games budget).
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
class RunSpec(RunIdentity):
    """One run of a study: everything a worker needs, as plain data (it travels to pool / Ray workers).

    Attributes:
        study, setup, env_id, algo, critic, variant, seed, run_id: the results columns of this run
            (:class:`~sb3_marl_gnn.zoo.study.results.RunIdentity`).
        conf_file: the config file (``-conf``), absolute.
        params: ``-params`` overrides ``{key: value}`` (strings are parsed as ``-params`` parses them).
        env_kwargs: ``--env-kwargs`` overrides.
        games: the training budget in games.
        protocol: the evaluation protocol.
        run_dir: the run's own log folder (``-f``), absolute.
        eval_sizes: the team sizes (``"3v5"``) the run's policies are evaluated at besides the protocol's
            evaluations, its training size included; empty: no transfer evaluation. Not part of what the run
            is (:func:`~sb3_marl_gnn.zoo.study.results.spec_digest`): adding sizes to a finished study only
            adds evaluations.
        setup_key: with ``eval_sizes``, :func:`setup_key` of the run's set-up: runs with the same key,
            critic and variant are the same set-up at other sizes (the report's from-scratch runs).
    """

    conf_file: str
    params: dict[str, Any]
    env_kwargs: dict[str, Any]
    games: int
    protocol: Protocol
    run_dir: str
    eval_sizes: tuple[str, ...] = ()
    setup_key: str = ""


@dataclasses.dataclass(frozen=True)
class Study:
    """A parsed study file (``eval_sizes``: the study's evaluation sizes, empty for none)."""

    name: str
    path: str
    seeds: tuple[int, ...]
    protocol: Protocol
    setups: dict[str, dict[str, Any]]
    factors: dict[str, Any]
    quick: dict[str, Any]
    eval_sizes: tuple[str, ...] = ()


def _check_keys(data: dict[str, Any], valid: tuple[str, ...], where: str) -> None:
    """Refuse keys not in ``valid``, naming the closest valid key."""
    for key in data:
        if key not in valid:
            close = difflib.get_close_matches(str(key), valid, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{where}: unknown key {key!r}{hint} Valid keys: {', '.join(valid)}")


def check_slug(value: Any, where: str, what: str = "name", maximum: int = MAX_NAME,
               extra: str = "", hint: str = "", leading_dash: bool = False) -> str:
    """``value`` if it is safe as (part of) a folder name, else a ``ValueError`` that says why.

    Args:
        value: the name.
        where: the study file's key, for the message.
        what: what the name is, for the message.
        maximum: the longest name allowed.
        extra: characters allowed beyond :data:`SLUG_CHARS` (a variant's ``=`` and ``;``).
        hint: appended to the message (how else to say it).
        leading_dash: allow a leading ``-`` (a factor value's label such as ``-1``: it is never a whole folder
            name, the variant starts with the factor's name).
    """
    allowed = SLUG_CHARS | set(extra)
    if not isinstance(value, str) or not value:
        raise ValueError(f"{where}: a {what} must be a non-empty string, got {value!r}")
    bad = sorted({c for c in value if c not in allowed})
    leading = (".",) if leading_dash else (".", "-")
    if bad or value.startswith(leading) or len(value) > maximum:
        why = (f"it holds {''.join(bad)!r}" if bad else f"it starts with {value[0]!r}" if value.startswith(leading)
               else f"it is {len(value)} characters long")
        raise ValueError(f"{where}: the {what} {value[:80]!r} cannot be part of a folder name ({why}); use at most "
                         f"{maximum} of the characters A-Z a-z 0-9 _ . + -{' ' + ' '.join(extra) if extra else ''}, "
                         f"not starting with {' or '.join(repr(c) for c in leading)}{hint}")
    return value


def check_no_output_paths(data: Any, where: str, depth: int = 0) -> None:
    """Refuse a key of :data:`PATH_KEYS` anywhere in ``data`` (a study's block, ``params`` or bundle).

    A study writes every file of a run in the run's folder; a callback or wrapper argument that names
    another place (CheckpointCallback's ``save_path``, VecMonitor's ``filename``, ...) would write outside
    ``-f``. Strings are searched too: ``-params`` values are Python literals (``"dict(save_path='/x')"``).
    """
    if depth > 50:
        return  # the safe loader already bounds the depth; this only stops the walk
    if isinstance(data, dict):
        for key, value in data.items():
            name = str(key).rsplit(".", 1)[-1]
            if name in PATH_KEYS or name.endswith(("_path", "_dir", "_folder", "_file")):
                raise ValueError(f"{where}: {key!r} names where a run writes; a study file may not set it (each "
                                 "run writes its files in its own run folder under -f). Remove it, or give it in "
                                 "a config file (config:), where it is kept behind a warning")
            check_no_output_paths(value, f"{where}.{key}", depth + 1)
    elif isinstance(data, (list, tuple)):
        for i, value in enumerate(data):
            check_no_output_paths(value, f"{where}[{i}]", depth + 1)
    elif isinstance(data, str):
        for key in PATH_KEYS:
            if f"{key}=" in data.replace(" ", "") or f"'{key}'" in data or f'"{key}"' in data:
                raise ValueError(f"{where}: {data[:80]!r} sets {key!r}, which names where a run writes; a study "
                                 "file may not set it (each run writes its files in its own run folder under -f)")


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a mapping of key: value, got {value!r}")
    for key in value:
        if not isinstance(key, str):
            raise ValueError(f"{where}: keys must be strings, got {key!r}")
    return dict(value)


def parse_protocol(data: Any, where: str = "protocol", base: Protocol | None = None) -> Protocol:
    """A :class:`Protocol` from a mapping (missing keys keep ``base``'s values).

    Raises:
        ValueError: for an unknown key (naming the closest) or a value that is not a positive int.
    """
    data = _mapping(data, where)
    _check_keys(data, PROTOCOL_KEYS, where)
    values = {}
    from sb3_marl_gnn.zoo.hyperparams import MAX_N_ENVS

    maxima = {"eval_seed": 2**31 - 1, "n_eval_envs": MAX_N_ENVS, "checkpoints": MAX_CHECKPOINTS,
              "n_evaluations": MAX_EVALUATIONS}
    for key, value in data.items():
        values[key] = check_int(f"{where}.{key}", value, whole_floats=True, minimum=0 if key == "eval_seed" else 1,
                                    maximum=maxima.get(key, MAX_GAMES))
    return dataclasses.replace(base or Protocol(), **values)


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return tuple(range(check_int(where, value, maximum=MAX_SEEDS, whole_floats=True)))
    if isinstance(value, list) and value and len(value) <= MAX_SEEDS:
        seeds = tuple(check_int(f"{where} item", s, 0, 2**31 - 1, whole_floats=True) for s in value)
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"{where} lists a seed twice: {list(seeds)}")
        return seeds
    raise ValueError(f"{where} must be a number of seeds (0..N-1) or a list of ints, got {value!r}")


def size_label(n_blue: int, n_red: int) -> str:
    """``"<n_blue>v<n_red>"``: a team size as the study writes it (``eval_sizes``, the transfer columns)."""
    return f"{int(n_blue)}v{int(n_red)}"


def parse_size(value: Any, where: str = "eval_sizes") -> tuple[int, int]:
    """``(n_blue, n_red)`` of an evaluation size ``"<N>v<M>"`` (1 <= N, M <= :data:`MAX_EVAL_TEAM`).

    Raises:
        ValueError: naming ``where``, for anything else.
    """
    match = EVAL_SIZE_PATTERN.match(value) if isinstance(value, str) else None
    if match is None:
        raise ValueError(f"{where}: {value!r} is not a team size; write <N>v<M>, N blue and M red drones (e.g. "
                         "3v5)")
    n_blue, n_red = int(match.group(1)), int(match.group(2))
    if not (1 <= n_blue <= MAX_EVAL_TEAM and 1 <= n_red <= MAX_EVAL_TEAM):
        raise ValueError(f"{where}: {value!r} has a team of more than {MAX_EVAL_TEAM} drones; evaluation sizes are "
                         f"<N>v<M> with 1 <= N, M <= {MAX_EVAL_TEAM}")
    return n_blue, n_red


def size_order(label: str) -> tuple[bool, int, int]:
    """Sort key of a size label: equal teams first (1v1, 2v2, ...), then the others by drones and blue's."""
    n_blue, n_red = (int(x) for x in label.split("v"))
    return (n_blue != n_red, n_blue + n_red, n_blue)


def check_eval_sizes(value: Any, where: str) -> tuple[str, ...]:
    """The ``eval_sizes`` list of a study file or set-up, checked.

    Raises:
        ValueError: naming ``where``, for a value that is not a non-empty list of ``<N>v<M>`` sizes with
            1 <= N, M <= :data:`MAX_EVAL_TEAM`, or that lists a size twice.
    """
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list of team sizes <N>v<M> (N blue, M red drones, 1 <= N, "
                         f"M <= {MAX_EVAL_TEAM}), e.g. [1v1, 2v2, 3v3, 3v5]; got {value!r}")
    seen: list[str] = []
    for i, item in enumerate(value):
        parse_size(item, f"{where}[{i}]")
        if item in seen:
            raise ValueError(f"{where} lists {item!r} twice; give each size once")
        seen.append(item)
    return tuple(seen)


#: Keys a factor, a bundle or ``params`` may not set, and where to set them instead.
_OWN_KEYS = {"policy": "through the critic factor", "learning_teams": "as the set-up's own key",
             "opponent": "as the set-up's own key", "n_timesteps": "through the games budget",
             "callback": "in a config file (the study adds its evaluation callback)"}


def _refuse_own_keys(params: dict[str, Any], where: str) -> None:
    for key, how in _OWN_KEYS.items():
        if key in params:
            raise ValueError(f"{where}: set {key!r} {how}, not here (the study sets it itself and would silently "
                             "override this value)")


def _check_factors(factors: Any, where: str) -> dict[str, Any]:
    factors = _mapping(factors, where)
    for name, values in factors.items():
        fwhere = f"{where}.{name}"
        check_slug(name, where, "factor name")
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
            if name in _OWN_KEYS:
                raise ValueError(f"{fwhere}: {name!r} cannot be crossed (use the critic factor for the policy, "
                                 "the set-ups for the teams and opponent and their games for the budget)")
            for value in values:
                check_slug(_label(value), fwhere, "factor value (as a label)", leading_dash=True,
                           hint=f"; give such a value as a named bundle instead ({name}: {{label: {{params: "
                                f"{{{name}: value}}}}}})")
            check_no_output_paths({name: values}, where)
        elif isinstance(values, dict):
            if not values:
                raise ValueError(f"{fwhere} has no values")
            for label, bundle in values.items():
                check_slug(label, fwhere, "bundle label")
                bundle = _mapping(bundle, f"{fwhere}.{label}")
                _check_keys(bundle, BUNDLE_KEYS, f"{fwhere}.{label}")
                _refuse_own_keys(_mapping(bundle.get("params"), f"{fwhere}.{label}.params"),
                                 f"{fwhere}.{label}.params")
                _mapping(bundle.get("env_kwargs"), f"{fwhere}.{label}.env_kwargs")
                check_no_output_paths(bundle, f"{fwhere}.{label}")
        else:
            raise ValueError(f"{fwhere} must be a list of values of the config key {name!r}, or a mapping of "
                             f"named bundles {{label: {{params: ..., env_kwargs: ...}}}}, got {values!r}")
        if len(values) != len({str(v) for v in values}):
            raise ValueError(f"{fwhere} lists a value twice: {values!r}")
    return factors


def _check_setup(name: Any, setup: Any, where: str, study_dir: pathlib.Path) -> dict[str, Any]:
    check_slug(name, where, "set-up name")
    setup = _mapping(setup, where)
    _check_keys(setup, SETUP_KEYS, where)
    for key in ("env", "algo", "games"):
        if key not in setup:
            raise ValueError(f"{where}: missing key {key!r} (every set-up names env, algo and games)")
    try:
        parse_env_id(setup["env"])
    except ValueError as err:
        raise ValueError(f"{where}.env: {err}") from None
    if not isinstance(setup["algo"], str) or setup["algo"].lower() not in ALGOS:
        raise ValueError(f"{where}.algo: unknown algorithm {setup['algo']!r}; the zoo knows {', '.join(ALGOS)}")
    setup["algo"] = setup["algo"].lower()
    setup["games"] = check_int(f"{where}.games", setup["games"], maximum=MAX_GAMES, whole_floats=True)
    if "full_games" in setup:
        # The study's own budget where this set-up runs fewer games (a scaled run that fits one sitting):
        # the report labels the set-up "scaled: <games> of <full_games> games". It is a label only.
        setup["full_games"] = check_int(f"{where}.full_games", setup["full_games"], maximum=MAX_GAMES,
                                        whole_floats=True)
        if setup["full_games"] < setup["games"]:
            raise ValueError(f"{where}.full_games ({setup['full_games']:,}) is the study's own budget of a scaled "
                             f"set-up, so it cannot be below its games ({setup['games']:,}); drop full_games for a "
                             "set-up that runs the full budget")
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
        check_no_output_paths(setup["block"], f"{where}.block")
    for key in ("params", "env_kwargs"):
        setup[key] = _mapping(setup.get(key), f"{where}.{key}")
        check_no_output_paths(setup[key], f"{where}.{key}")
    _refuse_own_keys(setup["params"], f"{where}.params")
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
    setup["factors"] = _check_factors(setup.get("factors"), f"{where}.factors")
    if "eval_sizes" in setup:
        setup["eval_sizes"] = check_eval_sizes(setup["eval_sizes"], f"{where}.eval_sizes")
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
    name = check_slug(data["name"], f"{where}.name", "study name")
    study_dir = pathlib.Path(path).resolve().parent
    setups_data = _mapping(data["setups"], f"{where}.setups")
    if not setups_data:
        raise ValueError(f"{where}.setups is empty: name at least one set-up")
    setups = {n: _check_setup(n, s, f"{where}.setups.{n}", study_dir) for n, s in setups_data.items()}
    quick = _mapping(data.get("quick"), f"{where}.quick")
    _check_keys(quick, QUICK_KEYS, f"{where}.quick")
    eval_sizes = check_eval_sizes(data["eval_sizes"], f"{where}.eval_sizes") if "eval_sizes" in data else ()
    return Study(name=name, path=where, seeds=_seeds(data.get("seeds", 1), f"{where}.seeds"),
                 protocol=parse_protocol(data.get("protocol"), f"{where}.protocol"), setups=setups,
                 factors=_check_factors(data.get("factors"), f"{where}.factors"), quick=quick,
                 eval_sizes=eval_sizes)


def quick_study(study: Study) -> Study:
    """The ``--quick`` version: the ``quick`` section's budget, seeds, protocol and overrides applied.

    Without a ``quick`` section: 32 games per run, 1 seed, 2 interim evaluations of 8 games, a final
    evaluation of 16 games, absolute factor 2, 4 evaluation copies. The name gets ``_quick`` so the
    results never mix with the real study's.
    """
    quick = study.quick
    games = check_int(f"{study.path}.quick.games", quick.get("games", 32), maximum=MAX_GAMES,
                      whole_floats=True)
    protocol = parse_protocol(quick.get("protocol", {}), f"{study.path}.quick.protocol",
                              base=Protocol(n_evaluations=2, eval_games=8, final_games=16, absolute_factor=2,
                                            n_eval_envs=4, eval_seed=study.protocol.eval_seed, checkpoints=2))
    params = _mapping(quick.get("params"), f"{study.path}.quick.params")
    _refuse_own_keys(params, f"{study.path}.quick.params")
    env_kwargs = _mapping(quick.get("env_kwargs"), f"{study.path}.quick.env_kwargs")
    check_no_output_paths({"params": params, "env_kwargs": env_kwargs}, f"{study.path}.quick")
    setups = {}
    for name, setup in study.setups.items():
        setups[name] = {**{k: v for k, v in setup.items() if k not in ("seeds", "full_games")}, "games": games,
                        "params": {**setup["params"], **params}, "env_kwargs": {**setup["env_kwargs"], **env_kwargs}}
    seeds = _seeds(quick.get("seeds", 1), f"{study.path}.quick.seeds")
    return dataclasses.replace(study, name=study.name + "_quick", seeds=seeds, protocol=protocol, setups=setups)


BUDGETS_FILE = "budgets.json"
"""Beside a study's results.csv: its scaled set-ups' budgets (:func:`scaled_budgets`), for the report's labels."""


def read_budgets(root: pathlib.Path) -> dict[str, dict[str, int]]:
    """The scaled set-ups' budgets of ``<root>/budgets.json`` (the runner and the merge write it; none: ``{}``).

    Raises:
        ValueError: for a file that is not a JSON object of ``{"games": int, "full_games": int}`` entries.
    """
    path = root / BUDGETS_FILE
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a budgets file ({err}); delete it and run the study command again") from None
    ok = isinstance(data, dict) and all(
        isinstance(v, dict) and set(v) == {"games", "full_games"} and all(type(x) is int for x in v.values())
        for v in data.values())
    if not ok:
        raise ValueError(f"{path}: expected {{set-up: {{\"games\": int, \"full_games\": int}}}}; delete it and run "
                         "the study command again")
    return data


def write_budgets(folder: pathlib.Path, budgets: dict[str, dict[str, int]]) -> None:
    """``budgets.json`` beside ``results.csv``: the scaled set-ups (:func:`~sb3_marl_gnn.zoo.study.spec.
    scaled_budgets`) whose "scaled" labels the report reads; with none the file is removed, so a study file that
    drops its last scaled set-up drops the label too."""
    from sb3_marl_gnn.common.io.save_util import atomic_write_text  # here: the command line starts without torch

    if budgets:
        atomic_write_text(folder / BUDGETS_FILE, json.dumps(budgets, indent=1, sort_keys=True) + "\n")
    else:
        (folder / BUDGETS_FILE).unlink(missing_ok=True)


def scaled_budgets(study: Any) -> dict[str, dict[str, int]]:
    """``{set-up: {"games": g, "full_games": F}}`` of the study's scaled set-ups (those with ``full_games``
    above their ``games``), for the report's label."""
    return {name: {"games": setup["games"], "full_games": setup["full_games"]}
            for name, setup in study.setups.items() if setup.get("full_games", setup["games"]) > setup["games"]}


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
    from sb3_marl_gnn.zoo.hyperparams import config_path

    forced = None
    if seeds is not None:
        forced = tuple(range(check_int("--seeds", seeds, maximum=MAX_SEEDS, whole_floats=True)))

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
        eval_sizes = run_eval_sizes(setup, study.eval_sizes)
        block = config_block(setup, conf_file) if eval_sizes else {}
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
                check_slug(variant or "default", f"{study.path}.setups.{setup_name}", "variant",
                           maximum=MAX_VARIANT, extra="=;")
                critic_name = critic or "config"
                key = setup_key(setup, block, params, env_kwargs, conf_file) if eval_sizes else ""
                for seed in seeds_of(setup):
                    run_id = f"{setup_name}/{critic_name}/{variant or 'default'}/seed_{seed}"
                    runs.append(RunSpec(study=study.name, setup=setup_name, env_id=setup["env"], algo=setup["algo"],
                                        critic=critic_name, variant=variant, seed=int(seed), run_id=run_id,
                                        conf_file=conf_file, params=params, env_kwargs=env_kwargs,
                                        games=setup["games"], protocol=study.protocol,
                                        run_dir=str(inside(study_dir / "runs" / run_id, study_dir, run_id)),
                                        eval_sizes=eval_sizes, setup_key=key))
    return runs


def run_eval_sizes(setup: dict[str, Any], study_sizes: tuple[str, ...]) -> tuple[str, ...]:
    """The sizes a set-up's runs are evaluated at: its own ``eval_sizes``, else the study's, with its training
    size added when missing (the from-scratch row and the transfer score read each run's own size); empty
    when neither names any (no transfer evaluation)."""
    sizes = tuple(setup.get("eval_sizes", study_sizes))
    if not sizes:
        return ()
    env = parse_env_id(setup["env"])
    own = size_label(env.n_blue, env.n_red)
    return sizes if own in sizes else (*sizes, own)


def config_block(setup: dict[str, Any], conf_file: str) -> dict[str, Any]:
    """The config block a set-up's runs read: its inline ``block``, or its env id's block of the config file
    (merged over ``default``)."""
    from sb3_marl_gnn.zoo.hyperparams import block_for_env, load_config_file

    if "block" in setup:
        return dict(setup["block"])
    return block_for_env(load_config_file(conf_file), setup["env"], conf_file)


def setup_key(setup: dict[str, Any], block: dict[str, Any], params: dict[str, Any], env_kwargs: dict[str, Any],
              conf_file: str) -> str:
    """12 hex digits naming a set-up's settings up to its team sizes (docs/study.md, "Transfer across team
    sizes"): the algorithm, the games budget, the config block with the run's ``params`` over it and the game
    fields, without :data:`SIZE_FREE_KEYS`. Two set-ups with the same key, critic and variant differ only in
    their env's sizes (and who learns), so one's runs are the other's from-scratch runs at their size.

    A config file counts by its name (``mappo.yml``) and the block it gives the env id, so a file whose
    blocks differ between sizes (the zoo's own) makes set-ups that do not match; inline blocks match when
    equal.
    """
    merged = {k: v for k, v in {**block, **params}.items() if k not in SIZE_FREE_KEYS}
    source = "block" if "block" in setup else pathlib.Path(conf_file).name
    data = {"algo": setup["algo"], "games": setup["games"], "source": source, "config": merged,
            "env_kwargs": env_kwargs}
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=repr).encode("utf-8")).hexdigest()[:12]


def inside(path: pathlib.Path, root: pathlib.Path, what: str) -> pathlib.Path:
    """``path`` resolved, proven to lie under ``root`` (resolved): the last guard before a folder is made.

    Raises:
        ValueError: if ``path`` resolves outside ``root`` (through ``..`` or a symbolic link).
    """
    resolved, base = path.resolve(), root.resolve()
    if resolved != base and base not in resolved.parents:
        raise ValueError(f"{what}: its folder {resolved} lies outside the study folder {base}; the study writes "
                         "nothing outside it (a name with '..' or a symbolic link in the study folder?)")
    return resolved


def write_inline_configs(study: Study, log_folder: str | pathlib.Path) -> list[pathlib.Path]:
    """Write each inline ``block`` set-up as ``<study dir>/configs/<setup>.yml`` (its ``-conf`` file)."""
    from sb3_marl_gnn.common.io.save_util import atomic_write_text

    out = []
    root = pathlib.Path(log_folder) / "studies" / study.name
    for name, setup in study.setups.items():
        if "block" in setup:
            path = inside(root / "configs" / f"{name}.yml", root, f"set-up {name!r}")
            text = yaml.safe_dump({setup["env"]: setup["block"]}, sort_keys=True)
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                atomic_write_text(path, text)
            out.append(path)
    return out
