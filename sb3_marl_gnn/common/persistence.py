"""Safe save / load of the library's algorithms (``docs/design.md``, "Safe loading").

A model file is SB3's zip layout written by :mod:`sb3_marl_gnn.common.save_util`: the constructor's
plain-data arguments, the policy's alias, the spaces and schedules as JSON; weights as state dicts
read back with ``weights_only=True``. Nothing is unpickled unless the caller opts in. The file also
holds the game (every ``DefenceConfig`` field), the seed and the library and format versions, so a
model loaded without an env plays exactly the game it was trained on.
"""

from __future__ import annotations

import json
import math
import pathlib
import random
import re
import warnings
import zipfile
from collections import deque
from operator import attrgetter
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor, VecNormalize

from ..envs.config import DefenceConfig
from ..version import __version__
from .class_paths import decode_classes, encode_classes
from .init_params import _signature_params, validate_init_params
from .save_util import (
    PathLike,
    PathOrFile,
    atomic_write,
    file_label,
    load_zip,
    save_zip,
    schedule_from_data,
    schedule_to_data,
    space_from_data,
    space_to_data,
    to_plain_data,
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
    #: The attributes a model file may set back from its ``included`` entry, each with the name of the
    #: method that validates and sets it, ``method(value, where)`` (``ValueError`` naming ``where``). Only
    #: what the algorithm itself saves is listed (MADDPGv2: its curriculum's state); ``load`` skips any
    #: other included name with a warning, so a file can never choose ``tensorboard_log``, ``policy`` or
    #: a ``batch_size`` (docs/safe_loading.md, "What a model file restores").
    _restorable_attributes: ClassVar[dict[str, str]] = {}
    #: Policy aliases for a goal-mode (``Dict``) observation space, by alias name (``{}``: none). ``load`` and
    #: the constructor pick from them when the observation space is a ``Dict`` (see :meth:`_policy_class_for`).
    goal_policy_aliases: ClassVar[dict[str, type]] = {}
    #: What ``save(exclude=...)`` may name besides the constructor arguments: top-level entries of the file.
    _excludable_entries: ClassVar[tuple[str, ...]] = ("learning_rate", "training_state", "game", "seed")

    @classmethod
    def _policy_class_for(cls, alias: str, observation_space: Any) -> type:
        """The policy class of ``alias`` for ``observation_space``: the goal-conditioned one of
        :attr:`goal_policy_aliases` for a ``Dict`` space (so ``MADDPG("GnnCriticPolicy", goal_env)`` works as
        SB3's ``"MultiInputPolicy"`` idiom would), else :attr:`policy_aliases`'s."""
        from gymnasium import spaces

        if isinstance(observation_space, spaces.Dict) and alias in cls.goal_policy_aliases:
            return cls.goal_policy_aliases[alias]
        return cls.policy_aliases[alias]

    def _policy_alias(self) -> str | None:
        """The alias name of the model's policy class (either alias table), ``None`` for another class."""
        for table in (self.policy_aliases, self.goal_policy_aliases):
            alias = next((name for name, klass in table.items() if klass is self.policy_class), None)
            if alias is not None:
                return alias
        return None

    def _check_save_names(self, exclude: set[str], include: list[str]) -> None:
        """``ValueError`` for a name of ``save(exclude=..., include=...)`` that the model does not have
        (SB3 ignores a misspelt name silently; here it is an error, so a file never lacks what was meant)."""
        excludable = set(self._init_params) | set(self._schedule_params) | set(self._excludable_entries)
        unknown = sorted(n for n in exclude if n not in excludable and not hasattr(self, n))
        if unknown:
            raise ValueError(f"save(exclude=...): {unknown} are not saved entries of {type(self).__name__}; "
                             f"the names it saves: {sorted(excludable)}")
        missing = sorted(n for n in include if not isinstance(n, str) or not hasattr(self, n))
        if missing:
            raise ValueError(f"save(include=...): {type(self).__name__} has no attributes {missing}")

    def save(self, path: PathOrFile, exclude: list[str] | None = None, include: list[str] | None = None,
             ) -> pathlib.Path | Any:
        """Write the model to ``path`` (``.zip`` added), atomically: a crash leaves any old file intact.

        Besides the weights and optimisers the file holds the training state (docs/checkpoints.md): the
        global RNG states, the library env's state, ``_last_obs``, the episode statistics and team
        win-rate windows. :meth:`resume` (or ``load(..., force_reset=False)`` for the env part) uses it.

        Args:
            path: the file, or an open binary file object (``io.BytesIO``, written in place).
            exclude: constructor arguments (or the entries ``learning_rate``, ``training_state``, ``game``,
                ``seed``) not to save: ``load`` then uses their defaults or its kwargs. Names of attributes
                that are never saved (``replay_buffer``, ``env``) are accepted and change nothing.
            include: further attributes to save (plain data only). ``load`` sets back only those the class
                lists in ``_restorable_attributes`` (validated); any other is saved for the caller to read
                (``load_zip(path)[0]["included"]``) and skipped by ``load`` with a warning (a warning here
                says so).

        Returns:
            The path written (the file object, for one).

        Raises:
            ValueError: if the policy is not an alias, an excluded or included name is not the model's, or
                an included attribute is not plain data.
        """
        excluded = set(exclude or ())
        self._check_save_names(excluded, list(include or ()))
        alias = self._policy_alias()
        if alias is None:
            raise ValueError(f"only the policy aliases {sorted(self.policy_aliases)} can be saved safely, "
                             f"not the class {self.policy_class.__name__}")
        data = {
            "format_version": FORMAT_VERSION,
            "algorithm": type(self).__name__,
            "sb3_marl_gnn_version": __version__,
            "policy_alias": alias,
            "init_params": {k: v for k, v in self._init_params.items() if k not in excluded},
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
            if name not in excluded:
                value = getattr(self, name)
                data[name] = None if value is None else schedule_to_data(value)
        config = getattr(self, "_config", None)
        if isinstance(config, DefenceConfig):
            data["game"] = config.to_dict()
        extra = {}
        for name in include or ():
            value = plain_init_params({name: getattr(self, name)}, strict=True)[name]
            extra[name] = value
        not_restored = sorted(set(extra) - set(self._restorable_attributes))
        if not_restored:
            warnings.warn(f"the included attributes {not_restored} are saved, but {type(self).__name__}.load does not "
                          f"set them back (it restores only {sorted(self._restorable_attributes)}); read them with "
                          "load_zip(path)[0]['included'] (docs/safe_loading.md)", UserWarning, stacklevel=2)
        if extra:
            data["included"] = extra
        names, _ = self._get_torch_save_params()
        state_dicts = {name: attrgetter(name)(self).state_dict() for name in names}
        # What an exact resume needs besides the weights (docs/checkpoints.md): small, plain data.
        if "training_state" not in excluded:
            training_state, arrays = self._get_training_state()
            training_state["arrays"], state_dicts[TRAINING_STATE_MEMBER] = arrays_to_tensors(arrays)
            data["training_state"] = training_state
        for name in excluded & set(self._excludable_entries):
            data.pop(name, None)
        return save_zip(path, data, state_dicts)

    @classmethod
    def load(cls, path: PathOrFile, env: Any = None, device: th.device | str = "auto",
             custom_objects: dict[str, Any] | None = None, print_system_info: bool = False,
             force_reset: bool = True, allow_pickle: bool = False, allow_other_game: bool = False,
             **kwargs: Any) -> Any:
        """Load a model saved by :meth:`save`.

        The weights, optimisers, counters (``num_timesteps``, episodes, updates, so the exploration
        schedule goes on where it was) and the episode statistics and team win-rate windows always come
        back. With ``force_reset=False`` and an env, the saved games continue too: the library env's
        state (and its ``VecNormalize`` / ``VecMonitor`` statistics) and ``_last_obs`` are restored, so
        ``learn(..., reset_num_timesteps=False)`` does not reset the env. For a bit-identical
        continuation use :meth:`resume`, which also restores the RNG states and the replay buffer.

        Args:
            path: the model file, or an open binary file object (``io.BytesIO``).
            env: the VecEnv to train or act on; its team sizes, spaces and game must match the file's.
                Without it the saved game is rebuilt, so ``predict`` and scripted opponents behave as
                when saved.
            device: torch device for the weights.
            custom_objects: ``{key: value}`` replacing what the file holds, as SB3: a constructor argument
                (``{"gamma": 0.9, "learning_rate": 1e-4, "exploration_std": 0.1}``) is passed to the
                constructor instead of the file's (``kwargs`` win over it); ``lr_schedule`` replaces the
                model's schedule after loading; any other name replaces the file's top-level data entry
                without reading it (never unpickled). A name that is none of these is ignored with a
                warning.
            print_system_info: print the versions the file was saved with and the current ones.
            force_reset: reset the env before the next ``learn`` (SB3's meaning). ``False`` continues the
                saved games when ``env`` is the library's env with the saved number of copies (else a
                warning says why not, and ``learn`` resets it).
            allow_pickle: read files whose data or weights need unpickling (only for files you trust:
                unpickling can run arbitrary code).
            allow_other_game: accept an env whose game parameters differ from the saved game.
            kwargs: constructor arguments to override (e.g. ``opponent=...``, ``learning_starts=0``).

        Returns:
            The model.

        Raises:
            ValueError: for a file that is not a model of this class, of a newer format, or whose teams,
                spaces or game differ from ``env``'s (the message names the differing fields), or whose
                training state is malformed.
        """
        model, _, _ = cls._load_file(path, env, device, custom_objects, print_system_info, force_reset,
                                     allow_pickle, allow_other_game, strict=False, kwargs=kwargs)
        return model

    @classmethod
    def _load_file(cls, path: PathLike, env: Any, device: th.device | str, custom_objects: dict[str, Any] | None,
                   print_system_info: bool, force_reset: bool, allow_pickle: bool, allow_other_game: bool,
                   strict: bool, kwargs: dict[str, Any]) -> tuple[Any, dict[str, Any] | None, dict[str, np.ndarray]]:
        """:meth:`load`, returning the model, the file's training state and its arrays (``strict``: as
        :meth:`resume` needs them, raising instead of warning)."""
        data, state_dicts, _ = load_zip(path, allow_pickle=allow_pickle, device="cpu",
                                        custom_objects=custom_objects)
        where = file_label(path)
        # SB3's custom_objects replace constructor arguments too (they live under init_params here); the
        # caller's kwargs win over them, as a kwarg would over the file's value.
        signature = _signature_params(cls)
        custom = dict(custom_objects or {})
        lr_schedule = custom.pop("lr_schedule", None)
        ctor_custom = {k: v for k, v in custom.items() if k in signature and k not in ("policy", "env", "device")}
        ignored = sorted(k for k in custom if k not in ctor_custom and k not in data)
        if ignored:
            warnings.warn(f"{where}: custom_objects {ignored} are neither arguments of {cls.__name__} nor entries of "
                          "the file: ignored", UserWarning, stacklevel=3)
        kwargs = {**ctor_custom, **kwargs}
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
        if "learning_rate" not in kwargs and "learning_rate" in data:  # else the constructor's default
            params["learning_rate"] = schedule_from_data(data["learning_rate"], f"{where}: learning_rate")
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
        policy_class = cls._policy_class_for(data["policy_alias"], obs_space)
        model = cls(policy=policy_class, env=env, device=device, _init_setup_model=False, **params)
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
        # Included attributes may depend on the game (a goal curriculum's goal lists): tell their setters
        # whether the caller accepted another game than the file's.
        model._allow_other_game = bool(allow_other_game)
        model._restore_included(data.get("included"), where)
        model.policy.to(model.device)
        if lr_schedule is not None:  # as SB3's custom_objects={"lr_schedule": ...}: read by every train()
            if not callable(lr_schedule):
                raise TypeError(f"custom_objects['lr_schedule'] must be a callable(progress_remaining) -> float, "
                                f"got {type(lr_schedule).__name__}")
            model.lr_schedule = lr_schedule
        training_state = data.get("training_state")
        arrays: dict[str, np.ndarray] = {}
        if training_state is not None:
            if not isinstance(training_state, dict) or training_state.get("format") != TRAINING_STATE_FORMAT:
                raise ValueError(f"{where}: the training state is of an unknown format; load it with the "
                                 "sb3_marl_gnn version that wrote it")
            arrays = tensors_to_arrays(training_state.get("arrays"), state_dicts.get(TRAINING_STATE_MEMBER, {}), where)
            model._set_statistics(training_state, where)
            algo_arrays = {k[len("algorithm/"):]: v for k, v in arrays.items() if k.startswith("algorithm/")}
            model._set_algorithm_state(training_state.get("algorithm") or {}, algo_arrays, where)
        elif strict:
            raise ValueError(f"{where} holds no training state (written by an older sb3_marl_gnn): it can be "
                             "loaded with load(), but not resumed exactly")
        model._last_obs = None  # as SB3 with force_reset: learn() resets the env ...
        if env is not None and not force_reset and training_state is not None:
            model._set_env_state(training_state, arrays, where, strict)  # ... unless the saved games go on
        return model, training_state, arrays

    def _restore_included(self, included: Any, where: str) -> None:
        """Set back the file's ``included`` attributes that the class lists in ``_restorable_attributes``,
        each through its validating method; warn about (and skip) any other name.

        Raises:
            ValueError: naming ``where``, if ``included`` is not a dict or a restorable value is invalid.
        """
        if included is None:
            return
        if not isinstance(included, dict):
            raise ValueError(f"{where}: 'included' must be a JSON object of attribute values, got "
                             f"{type(included).__name__}")
        restorable = self._restorable_attributes
        skipped = sorted(set(included) - set(restorable))
        if skipped:
            shown = [name if len(name) <= 40 else name[:37] + "..." for name in skipped[:10]]
            warnings.warn(f"{where} includes the attributes {shown}{' ...' if len(skipped) > 10 else ''}, which "
                          f"{type(self).__name__}.load does not set from a file (only {sorted(restorable)} are "
                          "restored, validated): they are skipped. Read them with load_zip(path)[0]['included'] "
                          "and set them yourself if you trust the file", UserWarning, stacklevel=4)
        for name, method in restorable.items():
            if name in included:
                getattr(self, method)(included[name], where)

    # ------------------------------------------------------------------ exact resume (docs/checkpoints.md)
    def checkpoint(self, path: PathLike, replay_buffer_path: PathLike | None = None,
                   ) -> tuple[pathlib.Path, pathlib.Path | None]:
        """Write everything an exact resume needs: the model file (with its training state) and, for an
        algorithm with a replay buffer, the buffer. :meth:`resume` reads both back.

        Call it between ``learn`` calls, or from :class:`~sb3_marl_gnn.common.callbacks.CheckpointCallback`
        (which waits for the clean points of the learn loop); a checkpoint taken in the middle of a
        VecEnv step (e.g. from another callback's ``_on_step``) misses that step's bookkeeping.

        Args:
            path: the model file (``.zip`` added).
            replay_buffer_path: the buffer file; default :func:`default_replay_buffer_path` of the model
                file (``<name>_replay_buffer.npz``, or rl-zoo's ``<prefix>_replay_buffer_<steps>_steps.npz``).

        Returns:
            ``(model_path, replay_buffer_path)``; the second is ``None`` without a replay buffer.
        """
        model_path = self.save(path)
        buffer_path = None
        if getattr(self, "replay_buffer", None) is not None and hasattr(self, "save_replay_buffer"):
            buffer_path = pathlib.Path(replay_buffer_path or default_replay_buffer_path(model_path))
            if buffer_path.suffix != ".npz":
                buffer_path = buffer_path.with_name(buffer_path.name + ".npz")
            self.save_replay_buffer(buffer_path)
        return model_path, buffer_path

    @classmethod
    def resume(cls, path: PathLike, env: Any, replay_buffer: PathLike | bool | None = None,
               device: th.device | str = "auto", allow_pickle: bool = False, allow_other_game: bool = False,
               **kwargs: Any) -> Any:
        """Load a checkpoint to go on training exactly as if it had never stopped.

        ``model = MADDPG.resume("ckpt/rl_model_4000_steps.zip", env)`` then
        ``model.learn(m, reset_num_timesteps=False)`` gives bit-identical weights to the run that wrote the
        checkpoint, in a fresh process too, when ``env`` is the library's env built with the same game
        and number of copies (its state, wrapped statistics and ``_last_obs`` are restored). Also restored:
        weights, optimisers, counters, episode statistics and team windows, the replay buffer, and the
        Python, numpy, torch and action-space RNG states (last, so nothing in loading consumes them).
        For an env that is not the library's own (e.g. a SuperSuit env) the env's state is not in the
        file: a warning says so and ``learn`` resets the env, so the games (not the model) start afresh.

        Args:
            path: the model file written by :meth:`checkpoint` or :meth:`save`.
            env: the VecEnv to train on (the same game, copies and wrappers as when saved).
            replay_buffer: the buffer file; ``None``: :func:`default_replay_buffer_path` (it must exist for
                an algorithm with a replay buffer); ``False``: start with an empty buffer.
            device, allow_pickle, allow_other_game, kwargs: as :meth:`load`.

        Returns:
            The model, ready for ``learn(..., reset_num_timesteps=False)``.

        Raises:
            ValueError: if ``env`` is None, the file holds no training state, or the saved env state does
                not fit ``env`` (another number of copies, game or wrapper chain).
            FileNotFoundError: if the replay buffer file is missing.
        """
        if env is None:
            raise ValueError("resume needs the env to go on training on; use load(path) to only act")
        model, training_state, arrays = cls._load_file(path, env, device, None, False, False, allow_pickle,
                                                       allow_other_game, strict=True, kwargs=kwargs)
        if replay_buffer is not False and getattr(model, "replay_buffer", None) is not None \
                and hasattr(model, "load_replay_buffer"):
            buffer_path = pathlib.Path(default_replay_buffer_path(path) if replay_buffer in (None, True)
                                       else replay_buffer)
            if not buffer_path.exists():
                raise FileNotFoundError(f"no replay buffer at {buffer_path} for {path}; pass replay_buffer=<file>, "
                                        "or replay_buffer=False to go on with an empty buffer (not exact)")
            with warnings.catch_warnings():
                # The env's state continues the buffer's unfinished episodes: nothing to truncate or warn.
                warnings.filterwarnings("ignore", message="the last trajectory of each copy is unfinished")
                model.load_replay_buffer(buffer_path, truncate_last_traj=False)
        assert training_state is not None  # _load_file(strict=True) raises otherwise
        set_global_rng_state(training_state.get("rng"), arrays, str(path))
        spaces_rng = training_state.get("space_rng") or {}
        _set_space_rng(model.action_space, spaces_rng.get("action_space"), str(path))
        _set_space_rng(model.observation_space, spaces_rng.get("observation_space"), str(path))
        return model

    def _get_algorithm_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Hook: an algorithm's own resume state outside its modules, as ``(json, arrays)`` (e.g. a goal
        curriculum's ratings). Default: nothing. Saved under ``training_state["algorithm"]``."""
        return {}, {}

    def _set_algorithm_state(self, state: dict[str, Any], arrays: dict[str, np.ndarray], where: str) -> None:
        """Hook: restore what :meth:`_get_algorithm_state` returned (validate first; ``ValueError`` naming
        ``where``). Called by ``load`` after the model is built. Default: nothing."""

    def _get_training_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Everything but the weights that an exact resume needs, as ``(json, arrays)`` (docs/checkpoints.md)."""
        state: dict[str, Any] = {"format": TRAINING_STATE_FORMAT,
                                 "progress_remaining": float(getattr(self, "_current_progress_remaining", 1.0))}
        arrays: dict[str, np.ndarray] = {}
        numbers = (int, float, np.integer, np.floating)
        for name in ("ep_info_buffer", "ep_success_buffer"):
            buffer = getattr(self, name, None)
            if buffer is None:
                state[name] = None
            elif name == "ep_info_buffer":  # Monitor / VecMonitor dicts: keep their numbers
                state[name] = [{k: to_plain_data(v) for k, v in info.items()
                                if isinstance(v, numbers) and not isinstance(v, bool)} for info in buffer]
            else:
                state[name] = [float(v) for v in buffer]
        team_stats = getattr(self, "_team_stats", None)
        state["team_stats"] = None if team_stats is None else {
            team: [to_plain_data(dict(r), "team statistics") for r in records] for team, records in team_stats.items()}
        state["rng"], rng_arrays = global_rng_state()
        arrays.update(rng_arrays)
        state["space_rng"] = {"action_space": _space_rng(getattr(self, "action_space", None)),
                              "observation_space": _space_rng(getattr(self, "observation_space", None))}
        state["env"] = None
        env = getattr(self, "env", None)
        if env is not None:
            wrappers, base = env_chain(env)
            env_desc: dict[str, Any] = {"class": type(base if base is not None else env).__name__, "state": None,
                                        "wrappers": []}
            if base is not None:
                env_state = dict(base.get_state())
                arrays.update({f"env/{k}": v for k, v in env_state.pop("arrays").items()})
                env_desc["state"] = env_state
                for i, wrapper in enumerate(wrappers):
                    desc, wrapper_arrays = _wrapper_state(wrapper, i)
                    env_desc["wrappers"].append(desc)
                    arrays.update(wrapper_arrays)
                # The learn loop's position in the games (SB3 keeps them with reset_num_timesteps=False).
                env_desc["last_obs"], a = _obs_arrays("last_obs", getattr(self, "_last_obs", None))
                arrays.update(a)
                original = getattr(self, "_last_original_obs", None) if getattr(self, "_vec_normalize_env", None) \
                    is not None else None
                env_desc["last_original_obs"], a = _obs_arrays("last_original_obs", original)
                arrays.update(a)
                starts = getattr(self, "_last_episode_starts", None)
                if starts is not None:
                    arrays["last_episode_starts"] = np.asarray(starts, dtype=bool)
            state["env"] = env_desc
        state["algorithm"], algo_arrays = self._get_algorithm_state()
        arrays.update({f"algorithm/{k}": v for k, v in algo_arrays.items()})
        return state, arrays

    def _set_statistics(self, state: dict[str, Any], where: str) -> None:
        """Restore the episode statistics, team windows, progress and the algorithm's own state."""
        progress = state.get("progress_remaining", 1.0)
        # Finite: a NaN progress would make every schedule (the learning rate) NaN at the next update.
        if isinstance(progress, bool) or not isinstance(progress, (int, float)) or not -1.0 <= progress <= 1.0:
            raise ValueError(f"{where}: progress_remaining must be a number in [-1, 1], got {progress!r}")
        window = getattr(self, "_stats_window_size", 100)
        infos = state.get("ep_info_buffer")
        successes = state.get("ep_success_buffer")
        team_stats = state.get("team_stats")
        if infos is not None:
            infos = _check_records(infos, (), "ep_info_buffer", where)
        if successes is not None and (not isinstance(successes, list)
                                      or not all(isinstance(v, (int, float)) for v in successes)):
            raise ValueError(f"{where}: saved ep_success_buffer must be a list of numbers")
        if team_stats is not None:
            if not isinstance(team_stats, dict):
                raise ValueError(f"{where}: saved team statistics must be a dict of lists")
            team_stats = {t: _check_records(r, ("win", "exit", "collisions_opponents"), f"team_stats[{t!r}]", where)
                          for t, r in team_stats.items()}
        algorithm = state.get("algorithm") or {}
        if not isinstance(algorithm, dict):
            raise ValueError(f"{where}: the algorithm's saved state must be a dict")
        self._current_progress_remaining = float(progress)
        if infos is not None:
            self.ep_info_buffer = deque(infos, maxlen=window)
        if successes is not None:
            self.ep_success_buffer = deque(successes, maxlen=window)
        live = getattr(self, "_team_stats", None)
        if team_stats is not None and live is not None:
            for team, records in team_stats.items():
                if team in live:
                    live[team].clear()
                    live[team].extend(records)

    def _set_env_state(self, state: dict[str, Any], arrays: dict[str, np.ndarray], where: str, strict: bool) -> None:
        """Continue the saved games in ``self.env``: its state, wrappers' statistics and ``_last_obs``.

        Raises:
            ValueError: with ``strict``, if the saved env state does not fit ``self.env`` (otherwise a
                warning, and ``learn`` resets the env).
        """
        env_desc = state.get("env")
        if not isinstance(env_desc, dict) or env_desc.get("state") is None:
            kind = env_desc.get("class") if isinstance(env_desc, dict) else None
            warnings.warn(f"{where} holds no env state (the env was {kind or 'not attached'}, not the library's "
                          "own DefenceVecEnv): learn() resets the env, so the games start afresh and the run is "
                          "not an exact continuation (docs/checkpoints.md)", stacklevel=4)
            return
        wrappers, base = env_chain(self.env)
        saved_wrappers = env_desc.get("wrappers") or []
        try:
            if base is None:
                raise ValueError(f"the saved games were played in a {env_desc.get('class')}, this env "
                                 f"({type(self.env).__name__}) is not the library's own")
            saved_classes = [w.get("class") if isinstance(w, dict) else None for w in saved_wrappers]
            if not isinstance(saved_wrappers, list) or saved_classes != [type(w).__name__ for w in wrappers]:
                raise ValueError(f"the env was wrapped in {[w.get('class') for w in saved_wrappers]}, this env "
                                 f"in {[type(w).__name__ for w in wrappers]}")
            saved_copies = env_desc["state"].get("n_copies") if isinstance(env_desc["state"], dict) else None
            if saved_copies != getattr(base, "n_copies", None):
                raise ValueError(f"the games were saved with {saved_copies} copies, this env has "
                                 f"{getattr(base, 'n_copies', None)}; build it with n_envs={saved_copies}")
            inner = "the file"  # the caller's message names the file
            last_obs = _obs_from_arrays("last_obs", env_desc.get("last_obs"), arrays, inner)
            original = _obs_from_arrays("last_original_obs", env_desc.get("last_original_obs"), arrays, inner)
            starts = arrays.get("last_episode_starts")
            n_rows = self.env.num_envs
            if last_obs is not None:
                _check_obs_like(last_obs, self.env.observation_space, n_rows, "_last_obs", inner)
            if original is not None:
                _check_obs_like(original, wrappers[0].venv.observation_space if wrappers else
                                self.env.observation_space, n_rows, "_last_original_obs", inner)
            if starts is not None and starts.shape != (n_rows,):
                raise ValueError(f"saved _last_episode_starts has shape {starts.shape}, need ({n_rows},)")
            env_state = dict(env_desc["state"])
            prefix = "env/"
            env_state["arrays"] = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
            base.set_state(env_state)  # validated completely before it changes anything
        except ValueError as err:
            if strict:
                raise ValueError(f"{where}: cannot continue the saved games in this env: {err}") from err
            warnings.warn(f"{where}: the saved games cannot continue in this env ({err}); learn() resets it",
                          stacklevel=4)
            return
        try:
            for i, (wrapper, desc) in enumerate(zip(wrappers, saved_wrappers)):
                if desc.get("unknown"):
                    warnings.warn(f"{where}: the state of the wrapper {desc.get('class')} is not saved (only "
                                  "VecNormalize and VecMonitor are): it starts afresh", stacklevel=4)
                _set_wrapper_state(wrapper, i, desc, arrays, where)
        except ValueError:
            base.reset()  # the env's state and the wrappers' disagree: learn() starts new games
            raise
        self._last_obs = last_obs
        if original is not None:
            self._last_original_obs = original
        if starts is not None:
            self._last_episode_starts = starts.copy()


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


# ----------------------------------------------------------------------------------------------------
# Training state: what an exact resume needs besides the weights (docs/checkpoints.md)
# ----------------------------------------------------------------------------------------------------

#: Name of the zip member (``training_state.pth``) holding the training state's arrays as tensors.
TRAINING_STATE_MEMBER = "training_state"
TRAINING_STATE_FORMAT = 1

# Bit generators a space's RNG may be rebuilt with: a name from a file is looked up here, never with
# an arbitrary getattr.
_BIT_GENERATORS = {name: getattr(np.random, name) for name in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")}
# torch has no unsigned types above uint8 that torch.save handles everywhere: store them bit-cast.
_SIGNED_VIEW = {np.dtype(np.uint16): np.int16, np.dtype(np.uint32): np.int32, np.dtype(np.uint64): np.int64}
_ARRAY_KINDS = "biuf"


def _plain_big_ints(value: Any) -> Any:
    """A bit generator's state with every int as a decimal string (128-bit PCG64 words stay exact)."""
    if isinstance(value, dict):
        return {str(k): _plain_big_ints(v) for k, v in value.items()}
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        return value
    return str(int(value))


def _from_big_ints(value: Any, where: str) -> Any:
    if isinstance(value, dict):
        return {k: v if k == "bit_generator" else _from_big_ints(v, where) for k, v in value.items()}
    if isinstance(value, str):
        if not value.lstrip("-").isdigit() or len(value) > 60:
            raise ValueError(f"{where}: expected an integer string, got {value[:40]!r}")
        return int(value)
    return value


def _obs_arrays(prefix: str, obs: Any) -> tuple[Any, dict[str, np.ndarray]]:
    """``(description, arrays)`` of an observation array, a dict of arrays, or ``None``."""
    if obs is None:
        return None, {}
    if isinstance(obs, dict):
        return {"keys": sorted(obs)}, {f"{prefix}/{k}": np.asarray(v) for k, v in obs.items()}
    return {"keys": None}, {prefix: np.asarray(obs)}


def _obs_from_arrays(prefix: str, desc: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    if desc is None:
        return None
    keys = desc.get("keys") if isinstance(desc, dict) else None
    names = [prefix] if keys is None else [f"{prefix}/{k}" for k in keys]
    missing = [n for n in names if n not in arrays]
    if missing:
        raise ValueError(f"{where}: the training state lacks the arrays {missing}")
    if keys is None:
        return arrays[prefix].copy()
    return {k: arrays[f"{prefix}/{k}"].copy() for k in keys}


def _check_obs_like(obs: Any, space: Any, n_rows: int, label: str, where: str) -> None:
    """``obs`` must be ``n_rows`` rows of ``space`` (an array, or a dict of arrays for a Dict space)."""
    if hasattr(space, "spaces"):
        if not isinstance(obs, dict) or sorted(obs) != sorted(space.spaces):
            raise ValueError(f"{where}: saved {label} does not have the keys {sorted(space.spaces)}")
        for key, sub in space.spaces.items():
            _check_obs_like(obs[key], sub, n_rows, f"{label}[{key!r}]", where)
        return
    if isinstance(obs, dict) or obs.shape != (n_rows, *space.shape):
        shape = "a dict" if isinstance(obs, dict) else obs.shape
        raise ValueError(f"{where}: saved {label} has shape {shape}, the env's rows need {(n_rows, *space.shape)}")


def _rms_arrays(prefix: str, rms: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A ``RunningMeanStd`` (or a dict of them, per observation key) as arrays."""
    if isinstance(rms, dict):
        desc, arrays = {}, {}
        for key, sub in rms.items():
            d, a = _rms_arrays(f"{prefix}/{key}", sub)
            desc[key] = d
            arrays.update(a)
        return {"per_key": desc}, arrays
    return {"count": float(rms.count)}, {f"{prefix}/mean": np.asarray(rms.mean), f"{prefix}/var": np.asarray(rms.var)}


def _set_rms(rms: Any, prefix: str, desc: Any, arrays: dict[str, np.ndarray], where: str) -> None:
    if isinstance(rms, dict):
        per_key = desc.get("per_key") if isinstance(desc, dict) else None
        if not isinstance(per_key, dict) or sorted(per_key) != sorted(rms):
            raise ValueError(f"{where}: the saved VecNormalize statistics are for other observation keys")
        for key, sub in rms.items():
            _set_rms(sub, f"{prefix}/{key}", per_key[key], arrays, where)
        return
    mean, var = arrays.get(f"{prefix}/mean"), arrays.get(f"{prefix}/var")
    if mean is None or var is None or mean.shape != rms.mean.shape or var.shape != rms.var.shape:
        raise ValueError(f"{where}: the saved VecNormalize statistics {prefix!r} do not fit the env's")
    count = desc.get("count") if isinstance(desc, dict) else None
    if isinstance(count, bool) or not isinstance(count, (int, float)):
        raise ValueError(f"{where}: VecNormalize count {prefix!r} must be a number, got {count!r}")
    rms.mean, rms.var, rms.count = mean.astype(np.float64), var.astype(np.float64), float(count)


def env_chain(env: Any) -> tuple[list[Any], Any]:
    """The ``VecEnvWrapper``s above the library's own env (outermost first) and that env.

    The library's env is the first one whose class defines ``get_state`` and ``set_state``
    (:class:`~sb3_marl_gnn.vec.DefenceVecEnv`); ``None`` if there is none (e.g. a SuperSuit env).
    Attribute look-ups go through the class, because a ``VecEnvWrapper`` forwards unknown attributes.
    """
    wrappers: list[Any] = []
    current = env
    while current is not None:
        if callable(getattr(type(current), "get_state", None)) and callable(getattr(type(current), "set_state", None)):
            return wrappers, current
        if not isinstance(current, VecEnvWrapper):
            break
        wrappers.append(current)
        current = current.venv
    return wrappers, None


def _wrapper_state(wrapper: Any, index: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The running state of the wrappers whose state is known (VecNormalize, VecMonitor)."""
    prefix = f"wrapper{index}"
    if isinstance(wrapper, VecNormalize):
        desc: dict[str, Any] = {"class": "VecNormalize"}
        arrays: dict[str, np.ndarray] = {f"{prefix}/returns": np.asarray(wrapper.returns)}
        if wrapper.norm_obs:
            desc["obs_rms"], a = _rms_arrays(f"{prefix}/obs_rms", wrapper.obs_rms)
            arrays.update(a)
        desc["ret_rms"], a = _rms_arrays(f"{prefix}/ret_rms", wrapper.ret_rms)
        arrays.update(a)
        desc["old_obs"], a = _obs_arrays(f"{prefix}/old_obs", getattr(wrapper, "old_obs", None))
        arrays.update(a)
        arrays[f"{prefix}/old_reward"] = np.asarray(wrapper.old_reward)
        return desc, arrays
    if isinstance(wrapper, VecMonitor):
        return ({"class": "VecMonitor", "episode_count": int(wrapper.episode_count)},
                {f"{prefix}/episode_returns": np.asarray(wrapper.episode_returns),
                 f"{prefix}/episode_lengths": np.asarray(wrapper.episode_lengths)})
    return {"class": type(wrapper).__name__, "unknown": True}, {}


def _set_wrapper_state(wrapper: Any, index: int, desc: dict[str, Any], arrays: dict[str, np.ndarray],
                       where: str) -> None:
    prefix = f"wrapper{index}"
    if desc.get("class") != type(wrapper).__name__:
        raise ValueError(f"{where}: the env was wrapped in {desc.get('class')!r} at depth {index}, this env in "
                         f"{type(wrapper).__name__!r}; wrap the env as it was when saved")
    if desc.get("unknown"):
        return

    def arr(name: str, like: np.ndarray) -> np.ndarray:
        value = arrays.get(f"{prefix}/{name}")
        if value is None or value.shape != np.shape(like):
            raise ValueError(f"{where}: saved {type(wrapper).__name__}.{name} does not fit the env "
                             f"(shape {None if value is None else value.shape}, need {np.shape(like)})")
        return value.astype(np.asarray(like).dtype)

    if isinstance(wrapper, VecNormalize):
        returns = arr("returns", wrapper.returns)
        old_obs = _obs_from_arrays(f"{prefix}/old_obs", desc.get("old_obs"), arrays, where)
        old_reward = arrays.get(f"{prefix}/old_reward")
        if old_reward is None or old_reward.ndim != 1:
            raise ValueError(f"{where}: saved VecNormalize.old_reward is missing or not 1-D")
        if old_obs is not None:
            _check_obs_like(old_obs, wrapper.venv.observation_space, wrapper.num_envs, "VecNormalize.old_obs", where)
        if wrapper.norm_obs:
            _set_rms(wrapper.obs_rms, f"{prefix}/obs_rms", desc.get("obs_rms"), arrays, where)
        _set_rms(wrapper.ret_rms, f"{prefix}/ret_rms", desc.get("ret_rms"), arrays, where)
        wrapper.returns, wrapper.old_reward = returns, old_reward.copy()
        if old_obs is not None:
            wrapper.old_obs = old_obs
    elif isinstance(wrapper, VecMonitor):
        returns = arr("episode_returns", wrapper.episode_returns)
        lengths = arr("episode_lengths", wrapper.episode_lengths)
        count = desc.get("episode_count")
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise ValueError(f"{where}: saved VecMonitor.episode_count must be an int >= 0, got {count!r}")
        wrapper.episode_returns, wrapper.episode_lengths, wrapper.episode_count = returns, lengths, count


def global_rng_state() -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Python's, numpy's legacy and torch's (CPU and, when initialised, CUDA) global RNG states as
    ``(json, arrays)``."""
    version, words, gauss_next = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    desc = {"python": {"version": int(version), "gauss_next": gauss_next},
            "numpy": {"name": str(name), "pos": int(pos), "has_gauss": int(has_gauss),
                      "cached_gaussian": float(cached)},
            "cuda_devices": 0}
    arrays = {"rng/python": np.asarray(words, dtype=np.uint32), "rng/numpy": np.asarray(keys, dtype=np.uint32),
              "rng/torch": th.get_rng_state().numpy()}
    if th.cuda.is_available() and th.cuda.is_initialized():
        states = th.cuda.get_rng_state_all()
        desc["cuda_devices"] = len(states)
        arrays.update({f"rng/cuda/{i}": s.numpy() for i, s in enumerate(states)})
    return desc, arrays


def set_global_rng_state(desc: Any, arrays: dict[str, np.ndarray], where: str) -> None:
    """Restore the states :func:`global_rng_state` returned (validated first).

    Raises:
        ValueError: naming ``where``, for a missing or malformed state.
    """
    try:
        py, npy = desc["python"], desc["numpy"]
        words, keys, torch_state = arrays["rng/python"], arrays["rng/numpy"], arrays["rng/torch"]
        if words.shape != (625,) or keys.shape != (624,) or torch_state.dtype != np.uint8 or npy["name"] != "MT19937":
            raise ValueError("unexpected shapes")
        gauss_next = py["gauss_next"]
        if gauss_next is not None and (isinstance(gauss_next, bool) or not isinstance(gauss_next, (int, float))):
            raise ValueError("gauss_next is not a number")
        python_state = (int(py["version"]), tuple(int(w) for w in words.tolist()), gauss_next)
        numpy_state = ("MT19937", keys.astype(np.uint32), int(npy["pos"]), int(npy["has_gauss"]),
                       float(npy["cached_gaussian"]))
        n_cuda = int(desc.get("cuda_devices", 0))
        cuda_states = [th.from_numpy(arrays[f"rng/cuda/{i}"].copy()) for i in range(n_cuda)]
        # Validate all three before setting any, on copies of the live states.
        saved = random.getstate(), np.random.get_state(), th.get_rng_state()
        try:
            random.setstate(python_state)
            np.random.set_state(numpy_state)
            th.set_rng_state(th.from_numpy(torch_state.copy()))
        except BaseException:
            random.setstate(saved[0])
            np.random.set_state(saved[1])
            th.set_rng_state(saved[2])
            raise
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{where}: the saved random number generator states are missing or malformed ({err})") from err
    if cuda_states and th.cuda.is_available() and th.cuda.device_count() >= len(cuda_states):
        th.cuda.set_rng_state_all(cuda_states)
    elif cuda_states:
        warnings.warn(f"{where} holds the RNG states of {len(cuda_states)} CUDA devices, this machine has "
                      f"{th.cuda.device_count() if th.cuda.is_available() else 0}: they are not restored", stacklevel=3)


def _space_rng(space: Any) -> Any:
    generator = getattr(space, "_np_random", None)
    return None if generator is None else _plain_big_ints(generator.bit_generator.state)


def _set_space_rng(space: Any, state: Any, where: str) -> None:
    if state is None or space is None:
        return
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise ValueError(f"{where}: a space's RNG is of unknown kind {name!r}; expected one of "
                         f"{sorted(_BIT_GENERATORS)}")
    bit_generator = _BIT_GENERATORS[name]()
    try:
        bit_generator.state = _from_big_ints(state, where)
    except (TypeError, ValueError, KeyError) as err:
        raise ValueError(f"{where}: a space's saved RNG state is malformed ({err})") from err
    space._np_random = np.random.Generator(bit_generator)


def arrays_to_tensors(arrays: dict[str, np.ndarray]) -> tuple[dict[str, str], dict[str, th.Tensor]]:
    """Numeric arrays as tensors for ``torch.save`` (unsigned types bit-cast) and their numpy dtypes."""
    dtypes, tensors = {}, {}
    for name, value in arrays.items():
        value = np.array(value, order="C", copy=True)  # not ascontiguousarray: it makes 0-d arrays 1-d
        if value.dtype.kind not in _ARRAY_KINDS:
            raise ValueError(f"training state array {name!r} has dtype {value.dtype}, not a numeric dtype")
        dtypes[name] = value.dtype.str
        view = value.view(_SIGNED_VIEW[value.dtype]) if value.dtype in _SIGNED_VIEW else value
        tensors[name] = th.from_numpy(view)
    return dtypes, tensors


def tensors_to_arrays(dtypes: Any, tensors: Any, where: str) -> dict[str, np.ndarray]:
    """The inverse of :func:`arrays_to_tensors`, checking every tensor against its recorded dtype."""
    if not isinstance(dtypes, dict) or not isinstance(tensors, dict) or set(dtypes) != set(tensors):
        raise ValueError(f"{where}: the training state's arrays and their list disagree; the file is damaged")
    out = {}
    for name, tensor in tensors.items():
        if not isinstance(tensor, th.Tensor):
            raise ValueError(f"{where}: training state entry {name!r} is not a tensor")
        try:
            dtype = np.dtype(dtypes[name])
        except TypeError as err:
            raise ValueError(f"{where}: training state array {name!r} has an unknown dtype") from err
        if dtype.kind not in _ARRAY_KINDS:
            raise ValueError(f"{where}: training state array {name!r} has dtype {dtype}, not a numeric dtype")
        value = tensor.numpy()
        if value.dtype.itemsize != dtype.itemsize:
            raise ValueError(f"{where}: training state array {name!r} is {value.dtype}, recorded as {dtype}")
        out[name] = value.view(dtype) if value.dtype != dtype else value
    return out


def _check_records(records: Any, keys: tuple[str, ...], label: str, where: str) -> list[dict[str, Any]]:
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise ValueError(f"{where}: saved {label} must be a list of dicts")
    for r in records:
        if not all(isinstance(r.get(k), (int, float)) for k in keys):
            raise ValueError(f"{where}: every record of {label} needs numbers under {list(keys)}, got {r}")
    return records


def default_replay_buffer_path(model_path: PathLike) -> pathlib.Path:
    """Where :meth:`SafeSaveMixin.checkpoint` writes the replay buffer of the model file ``model_path``.

    rl-zoo's names are kept: ``rl_model_<steps>_steps.zip`` -> ``rl_model_replay_buffer_<steps>_steps.npz``;
    any other ``<name>.zip`` -> ``<name>_replay_buffer.npz``.
    """
    return _companion_path(model_path, "replay_buffer")


def _companion_path(model_path: PathLike, kind: str) -> pathlib.Path:
    """The ``.npz`` file of ``kind`` that goes with a model file, in rl-zoo's naming:
    ``rl_model_<steps>_steps.zip`` -> ``rl_model_<kind>_<steps>_steps.npz``, ``<name>.zip`` ->
    ``<name>_<kind>.npz``."""
    path = pathlib.Path(model_path)
    name = path.name[:-4] if path.name.endswith(".zip") else path.name
    match = re.fullmatch(r"(.*)_(\d+)_steps", name)
    if match:
        return path.with_name(f"{match.group(1)}_{kind}_{match.group(2)}_steps.npz")
    return path.with_name(f"{name}_{kind}.npz")


# ----------------------------------------------------------------------------------------------------
# VecNormalize statistics in their own file, without pickle (docs/zoo.md, "normalize")
# ----------------------------------------------------------------------------------------------------

#: ``format`` entry of a VecNormalize statistics file's metadata, and the version this library reads.
VEC_NORMALIZE_FORMAT = "sb3_marl_gnn.VecNormalize"
VEC_NORMALIZE_FORMAT_VERSION = 1
#: The metadata member (a 0-d unicode array holding JSON: it loads without pickle).
_VEC_NORMALIZE_META = "meta"
#: Most bytes the members of a statistics file may inflate to (a few arrays of one observation's size).
VEC_NORMALIZE_MAX_BYTES = 16 * 2**20


def default_vec_normalize_path(model_path: PathLike) -> pathlib.Path:
    """Where the VecNormalize statistics that go with the model file ``model_path`` are written.

    SB3's ``CheckpointCallback`` names are kept with ``.npz`` for ``.pkl``:
    ``rl_model_<steps>_steps.zip`` -> ``rl_model_vecnormalize_<steps>_steps.npz``; any other
    ``<name>.zip`` -> ``<name>_vecnormalize.npz``.
    """
    return _companion_path(model_path, "vecnormalize")


def save_vec_normalize(vec_normalize: VecNormalize, path: PathLike) -> pathlib.Path:
    """Write a ``VecNormalize``'s statistics and settings as ``.npz``, without pickle (atomically).

    SB3's ``VecNormalize.save`` pickles the wrapper, so loading its file can run code; this file holds
    only numbers: ``obs_rms`` (one mean/var per normalised observation key) and ``ret_rms`` arrays, and
    a JSON ``meta`` entry with their counts, ``norm_obs``, ``norm_reward``, ``clip_obs``,
    ``clip_reward``, ``gamma``, ``epsilon`` and ``norm_obs_keys``. The running discounted returns of the
    current episodes are not saved (SB3's pickle drops them too). Read it with :func:`load_vec_normalize`.

    Args:
        vec_normalize: the wrapper.
        path: the file; ``.npz`` is appended when the suffix is not ``.npz``.

    Returns:
        The path written.

    Raises:
        TypeError: if ``vec_normalize`` is not a ``VecNormalize``.
    """
    if not isinstance(vec_normalize, VecNormalize):
        raise TypeError(f"save_vec_normalize takes a VecNormalize, got {type(vec_normalize).__name__}")
    path = pathlib.Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    meta: dict[str, Any] = {
        "format": VEC_NORMALIZE_FORMAT, "version": VEC_NORMALIZE_FORMAT_VERSION,
        "norm_obs": bool(vec_normalize.norm_obs), "norm_reward": bool(vec_normalize.norm_reward),
        "clip_obs": float(vec_normalize.clip_obs), "clip_reward": float(vec_normalize.clip_reward),
        "gamma": float(vec_normalize.gamma), "epsilon": float(vec_normalize.epsilon),
        "norm_obs_keys": None if vec_normalize.norm_obs_keys is None else [str(k) for k in vec_normalize.norm_obs_keys],
        "obs_rms": None,
    }
    arrays: dict[str, np.ndarray] = {}
    if vec_normalize.norm_obs:  # without norm_obs the wrapper has no obs_rms at all
        meta["obs_rms"], a = _rms_arrays("obs_rms", vec_normalize.obs_rms)
        arrays.update(a)
    meta["ret_rms"], a = _rms_arrays("ret_rms", vec_normalize.ret_rms)
    arrays.update(a)
    payload = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
    payload[_VEC_NORMALIZE_META] = np.array(json.dumps(meta))
    atomic_write(path, lambda f: np.savez(f, **payload))
    return path


def _read_vec_normalize_file(path: pathlib.Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The metadata and arrays of a statistics file, read without pickle and bounded in size."""
    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise ValueError(f"{path}: not a VecNormalize statistics .npz file ({err})") from err
    names = [info.filename for info in infos]
    if not all(n.endswith(".npy") for n in names) or len(set(names)) != len(names):
        raise ValueError(f"{path}: not a VecNormalize statistics .npz file (members {names[:10]})")
    total = sum(info.file_size for info in infos)
    if total > VEC_NORMALIZE_MAX_BYTES:
        raise ValueError(f"{path}: its arrays inflate to {total:,} bytes, over the {VEC_NORMALIZE_MAX_BYTES:,} a "
                         "statistics file needs; refused before reading")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
        # numpy refuses object arrays without allow_pickle: such a file may carry code, never read it.
        raise ValueError(f"{path}: cannot be read without unpickling, or is damaged ({err}); it is not a "
                         "statistics file written by save_vec_normalize") from err
    meta_array = arrays.pop(_VEC_NORMALIZE_META, None)
    if meta_array is None or meta_array.shape != () or meta_array.dtype.kind != "U":
        raise ValueError(f"{path}: no {_VEC_NORMALIZE_META!r} entry, so not a VecNormalize statistics file "
                         "(SB3's vecnormalize.pkl is a pickle and is never read)")
    try:
        meta = json.loads(str(meta_array[()]))
    except (json.JSONDecodeError, RecursionError) as err:
        raise ValueError(f"{path}: its metadata is not valid JSON ({err})") from err
    if not isinstance(meta, dict) or meta.get("format") != VEC_NORMALIZE_FORMAT:
        raise ValueError(f"{path}: its metadata does not describe a {VEC_NORMALIZE_FORMAT} file")
    if meta.get("version") != VEC_NORMALIZE_FORMAT_VERSION:
        raise ValueError(f"{path}: format version {meta.get('version')!r}; this library reads "
                         f"{VEC_NORMALIZE_FORMAT_VERSION} (upgrade sb3_marl_gnn)")
    for name, value in arrays.items():
        if value.dtype.kind != "f" or not np.all(np.isfinite(value)):
            raise ValueError(f"{path}: array {name!r} must hold finite floats, got {value.dtype} {value.shape}")
        if name.endswith("/var") and np.any(value < 0):
            raise ValueError(f"{path}: variance {name!r} has negative entries")
    return meta, arrays


def _number(meta: dict[str, Any], key: str, path: pathlib.Path, low: float, high: float = math.inf,
            low_open: bool = True) -> float:
    value = meta.get(key)
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value) \
        and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bound = (f"> {low}" if low_open else f">= {low}") + ("" if high == math.inf else f" and <= {high}")
        raise ValueError(f"{path}: {key} must be a finite number {bound}, got {value!r}")
    return float(value)


def _check_rms_fit(desc: Any, arrays: dict[str, np.ndarray], prefix: str, shape: tuple[int, ...], label: str,
                   path: pathlib.Path) -> None:
    """One saved RunningMeanStd against the shape the env's observations (or returns) have."""
    count = desc.get("count") if isinstance(desc, dict) else None
    if isinstance(count, bool) or not isinstance(count, (int, float)) or not math.isfinite(count) or count <= 0:
        raise ValueError(f"{path}: the count of {label} must be a finite number > 0, got {count!r}")
    for part in ("mean", "var"):
        value = arrays.get(f"{prefix}/{part}")
        if value is None:
            raise ValueError(f"{path}: the {part} of {label} is missing")
        if value.shape != shape:
            raise ValueError(f"{path}: the statistics of {label} have shape {value.shape}, the env's observations "
                             f"{shape}: play the game the run was trained on (its env_kwargs, team sizes and "
                             "goal mode), or train with this game")


def load_vec_normalize(path: PathLike, venv: Any, training: bool = False, norm_reward: bool | None = None,
                       ) -> VecNormalize:
    """Wrap ``venv`` in a ``VecNormalize`` with the statistics and settings of a :func:`save_vec_normalize` file.

    The file is read with ``np.load(allow_pickle=False)``: nothing in it can run code. Everything is
    checked before the wrapper is built: the format, every setting's type and range, and that the
    statistics fit ``venv``'s observations (shape; for a Dict observation space the keys).

    Args:
        path: the ``.npz`` file.
        venv: the VecEnv to wrap (the game the statistics were gathered on).
        training: update the statistics while stepping (``False`` to evaluate: frozen statistics).
        norm_reward: override the file's ``norm_reward`` (``False`` to evaluate: raw rewards);
            ``None`` keeps it.

    Returns:
        The wrapper, with the saved ``obs_rms`` / ``ret_rms``.

    Raises:
        TypeError: if ``training`` or ``norm_reward`` is not a bool.
        FileNotFoundError: if ``path`` does not exist.
        ValueError: naming the file, if it is not a statistics file, is damaged or needs unpickling, a
            setting is malformed, or the statistics do not fit ``venv`` (the message names the fix).
    """
    if not isinstance(training, bool) or (norm_reward is not None and not isinstance(norm_reward, bool)):
        raise TypeError(f"training and norm_reward must be bools (norm_reward may be None), got {training!r} and "
                        f"{norm_reward!r}")
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no VecNormalize statistics file at {path}")
    meta, arrays = _read_vec_normalize_file(path)
    flags = {}
    for key in ("norm_obs", "norm_reward"):
        if not isinstance(meta.get(key), bool):
            raise ValueError(f"{path}: {key} must be true or false, got {meta.get(key)!r}")
        flags[key] = meta[key]
    clip_obs = _number(meta, "clip_obs", path, 0.0)
    clip_reward = _number(meta, "clip_reward", path, 0.0)
    gamma = _number(meta, "gamma", path, 0.0, 1.0, low_open=False)
    epsilon = _number(meta, "epsilon", path, 0.0)
    keys = meta.get("norm_obs_keys")
    space = venv.observation_space
    is_dict = hasattr(space, "spaces") and isinstance(space.spaces, dict)
    if keys is not None and (not isinstance(keys, list) or not all(isinstance(k, str) for k in keys)):
        raise ValueError(f"{path}: norm_obs_keys must be a list of key names or null, got {keys!r}")
    expected: set[str] = {"ret_rms/mean", "ret_rms/var"}
    _check_rms_fit(meta.get("ret_rms"), arrays, "ret_rms", (), "the returns", path)
    if flags["norm_obs"]:
        obs_desc = meta.get("obs_rms")
        if is_dict:
            if keys is None:
                raise ValueError(f"{path}: the statistics are for one observation array, the env's observations "
                                 f"are a Dict with keys {sorted(space.spaces)}: play the game the run was trained "
                                 "on (its goal mode)")
            if not set(keys) <= set(space.spaces):
                raise ValueError(f"{path}: the statistics are for the observation keys {keys}, the env's are "
                                 f"{sorted(space.spaces)}: play the game the run was trained on (its goal mode)")
            per_key = obs_desc.get("per_key") if isinstance(obs_desc, dict) else None
            if not isinstance(per_key, dict) or sorted(per_key) != sorted(keys):
                raise ValueError(f"{path}: obs_rms must hold one entry per key of norm_obs_keys {keys}")
            for key in keys:
                _check_rms_fit(per_key[key], arrays, f"obs_rms/{key}", tuple(space.spaces[key].shape),
                               f"observation key {key!r}", path)
                expected |= {f"obs_rms/{key}/mean", f"obs_rms/{key}/var"}
        else:
            if keys is not None:
                raise ValueError(f"{path}: the statistics are for Dict observations (keys {keys}), the env's are "
                                 f"one array {space}: play the game the run was trained on (its goal mode)")
            _check_rms_fit(obs_desc, arrays, "obs_rms", tuple(space.shape), "the observations", path)
            expected |= {"obs_rms/mean", "obs_rms/var"}
    if set(arrays) != expected:
        raise ValueError(f"{path}: arrays {sorted(arrays)} do not match its settings, which need {sorted(expected)}")
    wrapper = VecNormalize(venv, training=training, norm_obs=flags["norm_obs"],
                           norm_reward=flags["norm_reward"] if norm_reward is None else norm_reward,
                           clip_obs=clip_obs, clip_reward=clip_reward, gamma=gamma, epsilon=epsilon,
                           norm_obs_keys=keys if is_dict else None)
    where = str(path)
    if flags["norm_obs"]:
        _set_rms(wrapper.obs_rms, "obs_rms", meta["obs_rms"], arrays, where)
    _set_rms(wrapper.ret_rms, "ret_rms", meta["ret_rms"], arrays, where)
    return wrapper
