"""rl-zoo-style hyperparameter files: reading, merging, checking and converting (docs/zoo.md, "Config files").

A file such as ``zoo_configs/maddpg.yml`` maps env ids (and ``default``) to blocks of keys. A block's keys
are the algorithm's constructor arguments plus the zoo's own keys (:data:`ZOO_KEYS`). Files are read with
``yaml.safe_load``; strings in rl-zoo's Python form go through :func:`~sb3_marl_gnn.zoo.literal.parse_literal`;
nothing is ``eval``-ed (docs/design.md, "Configuration is data").
"""

from __future__ import annotations

import copy
import difflib
import importlib
import inspect
import pathlib
import re
from typing import Any

import yaml
from stable_baselines3.common.utils import LinearSchedule

from .literal import parse_literal

#: Keys a block may hold besides the constructor's arguments.
ZOO_KEYS = ("n_envs", "n_timesteps", "normalize", "callback", "env_kwargs", "vec_env_wrapper")
#: Constructor arguments that the command line sets, never a config file.
CLI_ONLY = ("env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model")
#: Prefixes a dotted import path may start with unless ``--allow-import`` is given.
SAFE_IMPORT_PREFIXES = ("sb3_marl_gnn.", "stable_baselines3.")
#: ``VecNormalize`` arguments the ``normalize`` key may set (``venv`` and ``training`` are the zoo's).
NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs_keys")
#: ``norm_obs_keys`` of the goal-conditioned game (Dict observations) unless the config sets it: the
#: goals stay in game units (steps to hold out, a radius), as HER's ``compute_reward`` reads them.
GOAL_NORM_OBS_KEYS = ("observation",)
#: Where the shipped files live (top of the repository).
DEFAULT_CONFIG_DIR = pathlib.Path(__file__).resolve().parents[2] / "zoo_configs"

_BARE_WORD = re.compile(r"^[\w./:\-]+$")


def config_path(algo: str, conf_file: str | pathlib.Path | None = None) -> pathlib.Path:
    """The YAML file to read: ``conf_file`` if given, else ``zoo_configs/<algo>.yml`` of the repository (or,
    for a non-editable install, of the working directory).

    Raises:
        ValueError: if the file does not exist.
    """
    if conf_file is not None:
        path = pathlib.Path(conf_file)
    else:
        path = DEFAULT_CONFIG_DIR / f"{algo}.yml"
        if not path.is_file():
            path = pathlib.Path.cwd() / "zoo_configs" / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(f"hyperparameter file {str(path)!r} not found; pass -conf/--conf-file PATH")
    return path


def load_config_file(path: str | pathlib.Path) -> dict[str, dict[str, Any]]:
    """Read a config file with ``yaml.safe_load``.

    Returns:
        ``{env_id or "default": block}``.

    Raises:
        ValueError: if the file is not a mapping of mappings.
    """
    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ValueError(f"{path}: a config file maps env ids (or 'default') to blocks of key: value")
    return data


def block_for_env(data: dict[str, dict[str, Any]], env_id: str, where: str = "config") -> dict[str, Any]:
    """The block of ``env_id`` merged over ``default`` (either may be missing, not both).

    Raises:
        ValueError: if the file has neither ``env_id`` nor ``default``.
    """
    if env_id not in data and "default" not in data:
        raise ValueError(f"{where} has no block for {env_id!r} and no 'default'; it has {sorted(data)}")
    block = copy.deepcopy(data.get("default", {}))
    block.update(copy.deepcopy(data.get(env_id, {})))
    return block


def constructor_keys(algo_class: type) -> list[str]:
    """Names of the algorithm constructor's arguments that a config block may set."""
    params = inspect.signature(algo_class.__init__).parameters
    return [n for n, p in params.items() if n != "self" and n not in CLI_ONLY
            and p.kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)]


def check_keys(block: dict[str, Any], algo_class: type, where: str = "config") -> None:
    """Refuse keys that are neither constructor arguments nor zoo keys, naming the closest valid key.

    Raises:
        ValueError: on the first unknown key.
    """
    valid = constructor_keys(algo_class) + list(ZOO_KEYS)
    for key in block:
        if key in CLI_ONLY:
            raise ValueError(f"{where}: {key!r} is set on the command line (--{key.replace('_', '-')}), not in "
                             "a config block")
        if key not in valid:
            close = difflib.get_close_matches(str(key), valid, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{where}: unknown key {key!r} for {algo_class.__name__}{hint} Valid keys: "
                             f"{', '.join(sorted(valid))}")


def parse_cli_value(text: str) -> Any:
    """A ``key:value`` value from the command line: a literal, or a bare word (``heuristic``, a path).

    Raises:
        ValueError: for anything that is neither (e.g. a call other than ``dict(...)``).
    """
    try:
        return parse_literal(text)
    except ValueError:
        if _BARE_WORD.match(text):
            return text
        raise


def parse_key_values(items: list[str] | None, flag: str) -> dict[str, Any]:
    """rl-zoo's ``key:value`` flag arguments (``-params learning_rate:1e-3 batch_size:64``) as a dict.

    Raises:
        ValueError: for an item without ``:`` or with an unsafe value.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"{flag} takes key:value items, got {item!r}")
        out[key] = parse_cli_value(value)
    return out


def _maybe_literal(value: Any, key: str) -> Any:
    if isinstance(value, str):
        parsed = parse_literal(value)
        if not isinstance(parsed, dict):
            raise ValueError(f"{key} must be a mapping (or its dict(...) string), got {value!r}")
        return parsed
    if value is not None and not isinstance(value, dict):
        raise ValueError(f"{key} must be a mapping, got {value!r}")
    return value


def to_schedule(value: Any) -> Any:
    """rl-zoo's ``lin_<v>``: a linear schedule from ``v`` down to 0 over training; other values unchanged.

    Raises:
        ValueError: if the part after ``lin_`` is not a number.
    """
    if isinstance(value, str) and value.startswith("lin_"):
        try:
            start = float(value[4:])
        except ValueError as err:
            raise ValueError(f"lin_<v> needs a number, got {value!r}") from err
        return LinearSchedule(start, 0.0, 1.0)
    return value


def import_object(path: str, allow_import: bool = False) -> Any:
    """Import ``package.module.Name`` from ``sb3_marl_gnn.`` / ``stable_baselines3.`` (or anywhere with
    ``allow_import``).

    Raises:
        ValueError: for a path outside the allowed packages or one that does not import.
    """
    if not isinstance(path, str) or "." not in path:
        raise ValueError(f"an import path looks like package.module.Name, got {path!r}")
    if not allow_import and not path.startswith(SAFE_IMPORT_PREFIXES):
        raise ValueError(f"import path {path!r} is outside {', '.join(SAFE_IMPORT_PREFIXES)}: importing it "
                         "runs its code; pass --allow-import if you trust it")
    module_name, _, attr = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"cannot import {path!r}: {err}") from err


def _objects_with_kwargs(spec: Any, key: str, allow_import: bool) -> list[tuple[Any, dict[str, Any]]]:
    """``"a.B"``, ``{"a.B": {kwargs}}`` or a list of those -> ``[(object, kwargs)]``."""
    if spec is None:
        return []
    items = spec if isinstance(spec, list) else [spec]
    out = []
    for item in items:
        if isinstance(item, str):
            out.append((import_object(item, allow_import), {}))
        elif isinstance(item, dict) and len(item) == 1:
            path, kwargs = next(iter(item.items()))
            out.append((import_object(path, allow_import), dict(kwargs or {})))
        else:
            raise ValueError(f"{key} items are 'package.Name' or {{'package.Name': {{kwargs}}}}, got {item!r}")
    return out


def make_callbacks(spec: Any, allow_import: bool = False) -> list[Any]:
    """Instantiate the ``callback`` key's callbacks."""
    return [cls(**kwargs) for cls, kwargs in _objects_with_kwargs(spec, "callback", allow_import)]


def wrap_vec_env(env: Any, spec: Any, allow_import: bool = False) -> Any:
    """Apply the ``vec_env_wrapper`` key's VecEnv wrappers in order."""
    for cls, kwargs in _objects_with_kwargs(spec, "vec_env_wrapper", allow_import):
        env = cls(env, **kwargs)
    return env


def prepare_block(block: dict[str, Any], algo_class: type, where: str = "config") -> dict[str, Any]:
    """Check a merged block and convert its values (literal strings, ``lin_`` schedules, normalize).

    Returns:
        A new dict; ``policy_kwargs`` / ``env_kwargs`` / ``normalize`` as mappings (or bools).

    Raises:
        ValueError: for unknown keys or bad values.
    """
    check_keys(block, algo_class, where)
    out = dict(block)
    for key in ("policy_kwargs", "env_kwargs"):
        if key in out:
            out[key] = _maybe_literal(out[key], key)
    if isinstance(out.get("normalize"), str):
        text = out["normalize"].strip()
        # -params normalize:true arrives as the bare word "true" (YAML would have read a bool).
        out["normalize"] = {"true": True, "false": False}.get(text.lower()) if text.lower() in ("true", "false") \
            else _maybe_literal(text, "normalize")
    for key, value in list(out.items()):
        if key not in ZOO_KEYS:
            out[key] = to_schedule(value)
    if isinstance(out.get("train_freq"), list):  # YAML has no tuples; SB3 wants (n, "step")
        out["train_freq"] = tuple(out["train_freq"])
    for key in ("n_envs", "n_timesteps"):
        if key in out:
            value = out[key]
            if isinstance(value, float) and value.is_integer():
                value = int(value)  # YAML reads 1e5 as a float
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{where}: {key} must be a positive int, got {out[key]!r}")
            out[key] = value
    return out


def algorithm_kwargs(block: dict[str, Any]) -> dict[str, Any]:
    """The constructor arguments of a prepared block (the zoo's own keys removed)."""
    return {k: v for k, v in block.items() if k not in ZOO_KEYS}


def to_yaml_data(value: Any) -> Any:
    """A block value as plain YAML data (schedules as ``lin_<v>``, classes as dotted names, tuples as lists)."""
    if isinstance(value, LinearSchedule):
        return f"lin_{value.start}"
    if isinstance(value, dict):
        return {str(k): to_yaml_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_yaml_data(v) for v in value]
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def normalize_kwargs(value: Any, algo_class: type, hyperparams: dict[str, Any], dict_obs: bool,
                     ) -> dict[str, Any] | None:
    """The ``VecNormalize`` arguments of the ``normalize`` key, or ``None`` when it is off.

    As rl-zoo: ``true`` means SB3's defaults, a mapping (or its ``dict(...)`` string, parsed by
    :func:`prepare_block`) sets arguments, and ``gamma`` defaults to the algorithm's (the block's
    ``gamma``, else the constructor's default). For Dict observations (the goal-conditioned game)
    ``norm_obs_keys`` defaults to :data:`GOAL_NORM_OBS_KEYS`.

    Args:
        value: the key's value after :func:`prepare_block` (``None``, a bool or a dict).
        algo_class: the algorithm (its ``gamma`` default).
        hyperparams: the prepared block (its ``gamma``).
        dict_obs: whether the env's observations are a Dict.

    Returns:
        Keyword arguments for ``VecNormalize`` (without ``venv`` / ``training``), or ``None``.

    Raises:
        ValueError: for a value that is neither, an unknown argument (naming the closest), or a
            mistyped one.
    """
    if value is None or value is False:
        return None
    if value is True:
        kwargs: dict[str, Any] = {}
    elif isinstance(value, dict):
        kwargs = dict(value)
    else:
        raise ValueError(f"normalize must be true, false or a mapping of VecNormalize arguments such as "
                         f"\"dict(norm_obs=True, norm_reward=False)\", got {value!r}")
    for key in kwargs:
        if key not in NORMALIZE_KEYS:
            close = difflib.get_close_matches(str(key), NORMALIZE_KEYS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"normalize: unknown VecNormalize argument {key!r}{hint} Valid: "
                             f"{', '.join(NORMALIZE_KEYS)} (training is set by the zoo: on for the training env, "
                             "off for evaluation)")
    for key in ("norm_obs", "norm_reward"):
        if key in kwargs and not isinstance(kwargs[key], bool):
            raise ValueError(f"normalize: {key} must be true or false, got {kwargs[key]!r}")
    for key in ("clip_obs", "clip_reward", "gamma", "epsilon"):
        if key in kwargs:
            number = kwargs[key]
            if isinstance(number, bool) or not isinstance(number, (int, float)) or number <= 0 \
                    or (key == "gamma" and number > 1):
                raise ValueError(f"normalize: {key} must be a number > 0{' and <= 1' if key == 'gamma' else ''}, "
                                 f"got {number!r}")
            kwargs[key] = float(number)
    if "gamma" not in kwargs:
        gamma = hyperparams.get("gamma", inspect.signature(algo_class.__init__).parameters.get("gamma"))
        if isinstance(gamma, inspect.Parameter):
            gamma = gamma.default
        if isinstance(gamma, (int, float)) and not isinstance(gamma, bool):
            kwargs["gamma"] = float(gamma)
    keys = kwargs.get("norm_obs_keys")
    if keys is not None:
        if not dict_obs:
            raise ValueError("normalize: norm_obs_keys is for Dict observations (the goal-conditioned game); "
                             "remove it for this env")
        if not isinstance(keys, (list, tuple)) or not all(isinstance(k, str) for k in keys):
            raise ValueError(f"normalize: norm_obs_keys must be a list of observation keys, got {keys!r}")
        kwargs["norm_obs_keys"] = list(keys)
    elif dict_obs:
        kwargs["norm_obs_keys"] = list(GOAL_NORM_OBS_KEYS)
    return kwargs
