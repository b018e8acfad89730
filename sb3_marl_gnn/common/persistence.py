"""Safe save / load of the library's algorithms (``docs/design.md``, "Safe loading").

A model file is SB3's zip layout written by :mod:`sb3_marl_gnn.common.save_util`: the constructor's
plain-data arguments, the policy's alias, the spaces and schedules as JSON; weights as state dicts
read back with ``weights_only=True``. Nothing is unpickled unless the caller opts in. The file also
holds the game (every ``DefenceConfig`` field), the seed and the library and format versions, so a
model loaded without an env plays exactly the game it was trained on.
"""

from __future__ import annotations

import pathlib
import warnings
from operator import attrgetter
from typing import Any

import numpy as np
import torch as th

from ..envs.config import DefenceConfig
from ..version import __version__
from .class_paths import decode_classes, encode_classes
from .init_params import validate_init_params
from .save_util import (
    PathLike,
    load_zip,
    save_zip,
    schedule_from_data,
    schedule_to_data,
    space_from_data,
    space_to_data,
)

FORMAT_VERSION = 1


class SafeSaveMixin:
    """``save`` / ``load`` for algorithms that record their constructor arguments in ``_init_params``.

    The class must define ``policy_aliases``, ``_init_params`` (plain data), ``_team_sizes`` and
    ``_get_torch_save_params`` (names of the modules and optimisers to save). Constructor arguments
    that may be schedules besides ``learning_rate`` (PPO's ``clip_range``) are named in
    ``_schedule_params``: they are saved as top-level schedule entries, like ``learning_rate``, and
    passed back to the constructor on load (``custom_objects`` may replace them).
    """

    _schedule_params: tuple[str, ...] = ()

    def save(self, path: PathLike, exclude: list[str] | None = None, include: list[str] | None = None) -> None:
        """Write the model to ``path`` (``.zip`` added), atomically: a crash leaves any old file intact.

        Args:
            path: the file.
            exclude: constructor arguments not to save (``load`` then uses their defaults or its kwargs).
            include: further attributes to save (plain data only); ``load`` sets them back.

        Raises:
            ValueError: if the policy is not an alias, or an included attribute is not plain data.
        """
        alias = next((name for name, cls in self.policy_aliases.items() if cls is self.policy_class), None)
        if alias is None:
            raise ValueError(f"only the policy aliases {sorted(self.policy_aliases)} can be saved safely, "
                             f"not the class {self.policy_class.__name__}")
        data = {
            "format_version": FORMAT_VERSION,
            "algorithm": type(self).__name__,
            "sb3_marl_gnn_version": __version__,
            "policy_alias": alias,
            "init_params": {k: v for k, v in self._init_params.items() if k not in set(exclude or ())},
            "learning_rate": schedule_to_data(self.learning_rate),
            "observation_space": space_to_data(self.observation_space),
            "action_space": space_to_data(self.action_space),
            "team_sizes": dict(self._team_sizes),
            "num_timesteps": int(self.num_timesteps),
            "episode_num": int(self._episode_num),
            "n_updates": int(self._n_updates),
            "seed": self.seed,
        }
        for name in self._schedule_params:
            if name not in set(exclude or ()):
                value = getattr(self, name)
                data[name] = None if value is None else schedule_to_data(value)
        config = getattr(self, "_config", None)
        if isinstance(config, DefenceConfig):
            data["game"] = config.to_dict()
        extra = {}
        for name in include or ():
            value = plain_init_params({name: getattr(self, name)}, strict=True)[name]
            extra[name] = value
        if extra:
            data["included"] = extra
        names, _ = self._get_torch_save_params()
        state_dicts = {name: attrgetter(name)(self).state_dict() for name in names}
        save_zip(path, data, state_dicts)

    @classmethod
    def load(cls, path: PathLike, env: Any = None, device: th.device | str = "auto",
             custom_objects: dict[str, Any] | None = None, print_system_info: bool = False,
             force_reset: bool = True, allow_pickle: bool = False, allow_other_game: bool = False,
             **kwargs: Any) -> Any:
        """Load a model saved by :meth:`save`.

        Args:
            path: the model file.
            env: the VecEnv to train or act on; its team sizes, spaces and game must match the file's.
                Without it the saved game is rebuilt, so ``predict`` and scripted opponents behave as
                when saved.
            device: torch device for the weights.
            custom_objects: ``{key: value}`` replacing entries of the file's data without reading them
                (as SB3; never unpickled), e.g. ``{"learning_rate": 1e-4}``.
            print_system_info: print the versions the file was saved with and the current ones.
            force_reset: reset the env before the next ``learn`` (SB3's meaning).
            allow_pickle: read files whose data or weights need unpickling (only for files you trust:
                unpickling can run arbitrary code).
            allow_other_game: accept an env whose game parameters differ from the saved game.
            kwargs: constructor arguments to override (e.g. ``opponent=...``, ``learning_starts=0``).

        Returns:
            The model.

        Raises:
            ValueError: for a file that is not a model of this class, of a newer format, or whose teams,
                spaces or game differ from ``env``'s (the message names the differing fields).
        """
        data, state_dicts, _ = load_zip(path, allow_pickle=allow_pickle, device="cpu",
                                        custom_objects=custom_objects)
        where = str(path)
        version = data.get("format_version", 1)
        if not isinstance(version, int) or version > FORMAT_VERSION:
            raise ValueError(f"{where} has model format {version!r}, newer than this library's {FORMAT_VERSION} "
                             f"(sb3_marl_gnn {__version__}); upgrade sb3_marl_gnn (the file was written by "
                             f"{data.get('sb3_marl_gnn_version')!r})")
        if print_system_info:
            print(f"saved with sb3_marl_gnn {data.get('sb3_marl_gnn_version')}, format {version}; "
                  f"this is sb3_marl_gnn {__version__}, format {FORMAT_VERSION}, torch {th.__version__}")
        required = ("algorithm", "policy_alias", "init_params", "observation_space", "action_space", "team_sizes")
        missing = [k for k in required if k not in data]
        if missing:
            raise ValueError(f"{where} is not a sb3_marl_gnn model file: its data lacks {missing}")
        if data["algorithm"] != cls.__name__:
            raise ValueError(f"{where} holds a {data['algorithm']} model; load it with {data['algorithm']}.load")
        if data["policy_alias"] not in cls.policy_aliases:
            raise ValueError(f"{where}: unknown policy alias {data['policy_alias']!r}")
        obs_space = space_from_data(data["observation_space"], f"{where}: observation_space")
        act_space = space_from_data(data["action_space"], f"{where}: action_space")
        team_sizes = {str(k): int(v) for k, v in dict(data["team_sizes"]).items()}
        if env is not None:
            layout = getattr(env, "team_layout", None)
            if layout is not None and dict(layout.team_sizes) != team_sizes:
                raise ValueError(f"{where} was trained with teams {team_sizes}, but the env has "
                                 f"{dict(layout.team_sizes)}; make the env with the same n_blue / n_red")
            if env.observation_space != obs_space or env.action_space != act_space:
                raise ValueError(f"{where} expects observation space {obs_space} and action space {act_space}, "
                                 f"the env has {env.observation_space} and {env.action_space}; build the env "
                                 "with the same game parameters (n_landmarks, team sizes, goal mode)")
        game = None
        if data.get("game") is not None:
            try:
                game = DefenceConfig.from_kwargs(**dict(data["game"]))
            except (TypeError, ValueError) as err:
                raise ValueError(f"{where}: the saved game is invalid ({err})") from err
        params = decode_classes(dict(data["init_params"]), f"{where}: init_params")
        # Names, types and sizes checked before anything is built; machine paths never come from a file.
        params = validate_init_params(cls, params, where, overrides=kwargs)
        params["learning_rate"] = kwargs.get("learning_rate", schedule_from_data(data.get("learning_rate", 5e-4)))
        for name in cls._schedule_params:
            if name in data and name not in kwargs:
                value = data[name]  # a callable only when given through custom_objects
                if value is not None and not callable(value):
                    value = schedule_from_data(value, f"{where}: {name}")
                params[name] = value
        if params.get("opponent", "heuristic") is None:
            raise ValueError(f"{where} was trained against an opponent model that was not saved with it; pass "
                             "opponent=<model or path> (or 'heuristic') to load()")
        if game is not None and env is not None and not allow_other_game:
            from .multi_team import env_config, game_differences

            env_game = env_config(env)
            diff = game_differences(game, env_game) if env_game is not None else []
            if diff:
                raise ValueError(f"{where} was trained on another game: {'; '.join(diff)} (file != env); build the "
                                 "env with the saved parameters, or pass allow_other_game=True")
        model = cls(policy=data["policy_alias"], env=env, device=device, _init_setup_model=False, **params)
        model.observation_space, model.action_space = obs_space, act_space
        model._team_sizes = team_sizes
        if env is None and game is not None:
            model._config = game
        if model.seed is None and isinstance(data.get("seed"), int):
            model.seed = data["seed"]
        model._setup_model()
        load_state_dicts(model, state_dicts, where)
        model.num_timesteps = int(data.get("num_timesteps", 0))
        model._episode_num = int(data.get("episode_num", 0))
        model._n_updates = int(data.get("n_updates", 0))
        for name, value in dict(data.get("included") or {}).items():
            setattr(model, name, value)
        if env is not None and not force_reset:
            model._last_obs = None  # as SB3: learn() resets unless the caller keeps the env's state
        model.policy.to(model.device)
        return model


def load_state_dicts(model: Any, state_dicts: dict[str, Any], where: str, exact_match: bool = True) -> None:
    """Load the modules' and optimisers' state dicts named by ``model._get_torch_save_params()``."""
    names, _ = model._get_torch_save_params()
    absent = [n for n in names if n not in state_dicts]
    if exact_match and absent:
        raise ValueError(f"{where} lacks the weights {absent}; the file is incomplete or from another model")
    for name in names:
        if name not in state_dicts:
            continue
        try:
            attrgetter(name)(model).load_state_dict(state_dicts[name])
        except (RuntimeError, ValueError, KeyError) as err:
            raise ValueError(f"{where}: the weights of {name!r} do not fit this model ({err}). They were made "
                             "for other team sizes, observation sizes or network sizes.") from err


def _to_plain(value: Any) -> Any:
    """``value`` as JSON data (classes by import path); ``TypeError``/``ValueError`` if it is not data."""
    if isinstance(value, pathlib.Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, type):
        return encode_classes(value)
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"dict keys must be strings, got {list(value)}")
        return {k: _to_plain(v) for k, v in value.items()}
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"{type(value).__name__} is not plain data")


def plain_init_params(params: dict[str, Any], strict: bool = False) -> dict[str, Any]:
    """The constructor arguments worth saving, as plain data.

    Classes (``optimizer_class``, ``replay_buffer_class``, ...) are saved by import path and resolved
    on load from an allow-list (:mod:`~sb3_marl_gnn.common.class_paths`); other objects are dropped
    with a warning (they must be passed again to ``load``).

    Args:
        params: constructor arguments.
        strict: raise instead of dropping.

    Returns:
        The arguments as JSON data (a dropped one is ``None``).

    Raises:
        ValueError: with ``strict``, for a value that is not plain data.
    """
    out = {}
    for key, value in params.items():
        try:
            out[key] = _to_plain(value)
        except (TypeError, ValueError) as err:
            if strict:
                raise ValueError(f"{key}={value!r} cannot be saved as plain data ({err})") from err
            warnings.warn(f"{key}={value!r} is not plain data and is not saved; pass it again to load() ({err})",
                          stacklevel=3)
            out[key] = None
    return out
