"""Safe save / load of the library's algorithms (DESIGN.md contract 7).

A model file is SB3's zip layout written by :mod:`sb3_marl_gnn.common.save_util`: the constructor's
plain-data arguments, the policy's alias, the spaces and schedules as JSON; weights as state dicts
read back with ``weights_only=True``. Nothing is unpickled unless the caller opts in.
"""

from __future__ import annotations

import pathlib
import warnings
from operator import attrgetter
from typing import Any

import numpy as np
import torch as th

from .. import __version__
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
    ``_get_torch_save_params`` (names of the modules and optimisers to save).
    """

    def save(self, path: PathLike, exclude: list[str] | None = None, include: list[str] | None = None) -> None:
        """Write the model to ``path`` (``.zip`` added), atomically: a crash leaves any old file intact."""
        alias = next((name for name, cls in self.policy_aliases.items() if cls is self.policy_class), None)
        if alias is None:
            raise ValueError(f"only the policy aliases {sorted(self.policy_aliases)} can be saved safely, "
                             f"not the class {self.policy_class.__name__}")
        data = {
            "format_version": FORMAT_VERSION,
            "algorithm": type(self).__name__,
            "sb3_marl_gnn_version": __version__,
            "policy_alias": alias,
            "init_params": self._init_params,
            "learning_rate": schedule_to_data(self.learning_rate),
            "observation_space": space_to_data(self.observation_space),
            "action_space": space_to_data(self.action_space),
            "team_sizes": dict(self._team_sizes),
            "num_timesteps": int(self.num_timesteps),
            "episode_num": int(self._episode_num),
            "n_updates": int(self._n_updates),
        }
        names, _ = self._get_torch_save_params()
        state_dicts = {name: attrgetter(name)(self).state_dict() for name in names}
        save_zip(path, data, state_dicts)

    @classmethod
    def load(cls, path: PathLike, env: Any = None, device: th.device | str = "auto", allow_pickle: bool = False,
             **kwargs: Any) -> Any:
        """Load a model saved by :meth:`save`.

        Args:
            path: the model file.
            env: the VecEnv to train or act on; its team sizes and spaces must match the file's.
            device: torch device for the weights.
            allow_pickle: read files whose data or weights need unpickling (only for files you trust:
                unpickling can run arbitrary code).
            kwargs: constructor arguments to override (e.g. ``opponent=...``, ``learning_starts=0``).
        """
        data, state_dicts, _ = load_zip(path, allow_pickle=allow_pickle, device="cpu")
        where = str(path)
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
        params = dict(data["init_params"])
        params.update(kwargs)
        params["learning_rate"] = kwargs.get("learning_rate", schedule_from_data(data.get("learning_rate", 5e-4)))
        if params.get("opponent", "heuristic") is None:
            raise ValueError(f"{where} was trained against an opponent model that was not saved with it; pass "
                             "opponent=<model or path> (or 'heuristic') to load()")
        model = cls(policy=data["policy_alias"], env=env, device=device, _init_setup_model=False, **params)
        model.observation_space, model.action_space = obs_space, act_space
        model._team_sizes = team_sizes
        model._setup_model()
        load_state_dicts(model, state_dicts, where)
        model.num_timesteps = int(data.get("num_timesteps", 0))
        model._episode_num = int(data.get("episode_num", 0))
        model._n_updates = int(data.get("n_updates", 0))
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


def plain_init_params(params: dict[str, Any]) -> dict[str, Any]:
    """The constructor arguments worth saving, as plain data; objects that are not data are dropped
    with a warning (they must be passed again to ``load``)."""
    out = {}
    for key, value in params.items():
        if isinstance(value, (pathlib.Path,)):
            value = str(value)
        if isinstance(value, tuple):
            value = list(value)
        if isinstance(value, np.generic):
            value = value.item()
        if value is None or isinstance(value, (bool, int, float, str, list, dict)):
            out[key] = value
        else:
            warnings.warn(f"{key}={value!r} is not plain data and is not saved; pass it again to load()",
                          stacklevel=3)
            out[key] = None
    return out
