"""TEMPORARY team machinery of MAPPO, duplicating MADDPG's (``maddpg/algo.py``) on today's APIs.

Everything here is what the shared multi-team base in ``common/`` will provide (docs/design.md):
opponent drivers for the teams that do not learn, the action override of those teams, ``predict`` for
VecEnv rows or a PettingZoo dict, per-team episode statistics, ``set_env`` checks and
``set_parameters``. It is kept in this one module so that MAPPO can switch to the base by replacing
:class:`TeamGlue` in its bases; nothing MAPPO-specific lives here except the hook
:meth:`TeamGlue._learning_actions`.
"""

from __future__ import annotations

import importlib
import pathlib
from collections import deque
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import safe_mean

from ..common.layout import TeamLayout
from ..common.opponents import TeamDriver, make_driver
from ..common.persistence import load_state_dicts
from ..common.save_util import load_zip
from ..envs.config import DefenceConfig

NO_LAYOUT = ("{who} needs a VecEnv that says which rows form which team (team_layout): build it with "
             "sb3_marl_gnn.make_defence_vec_env(...), or adapt a SuperSuit env with "
             "sb3_marl_gnn.vec.from_supersuit(...)")


def check_team_env(env: Any, who: str) -> None:
    """Raise ``ValueError`` unless ``env`` has a ``team_layout``."""
    if env is not None and getattr(env, "team_layout", None) is None:
        raise ValueError(NO_LAYOUT.format(who=who))


def env_config(env: Any) -> DefenceConfig:
    """The game's config of a library VecEnv (directly, or through wrappers with ``get_attr``)."""
    config = getattr(env, "config", None)
    if not isinstance(config, DefenceConfig):
        config = env.get_attr("config", indices=[0])[0]
    return config


class TeamGlue:
    """Mix-in: teams, opponents, ``predict``, statistics. Needs ``learning_teams``, ``opponent``,
    ``_team_sizes``, ``policy`` and ``device`` on the algorithm, and the hook ``_learning_actions``."""

    learning_teams: tuple[str, ...]
    opponent: Any
    _team_sizes: dict[str, int]

    # ------------------------------------------------------------ env parts
    def _setup_team_parts(self, env: Any) -> None:
        """Opponent drivers and per-team bookkeeping for ``env``."""
        layout: TeamLayout = env.team_layout
        if dict(layout.team_sizes) != self._team_sizes:
            raise ValueError(f"the model's teams are {self._team_sizes}, the env's {dict(layout.team_sizes)}")
        self._layout = layout
        self._config = env_config(env)
        self._drivers: dict[str, TeamDriver] = {}
        for team in layout.teams:
            if team not in self.learning_teams:
                if self.opponent is None:
                    raise ValueError(f"team {team!r} does not learn: pass opponent='heuristic' or a trained model")
                self._drivers[team] = make_driver(team, self._resolve_opponent(self.opponent), self._config,
                                                  type(self))
        self._first_rows = {team: set(rows[:, 0].tolist()) for team, rows in layout.rows.items()}
        self._row_drone = np.zeros(layout.n_rows, dtype=np.int64)
        for rows in layout.rows.values():  # at most two teams
            self._row_drone[rows] = np.arange(rows.shape[1])

    def _resolve_opponent(self, opponent: Any) -> Any:
        """A model file path becomes the loaded model of whichever algorithm saved it (MADDPG, MAPPO, ...)."""
        if not isinstance(opponent, (str, pathlib.Path)) or opponent in ("heuristic", "passive"):
            return opponent
        path = pathlib.Path(opponent)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise ValueError(f"opponent {str(opponent)!r} is neither 'heuristic', 'passive' nor an existing model file")
        data, _, _ = load_zip(path, device="cpu")
        name = data.get("algorithm") if isinstance(data, dict) else None
        if name == type(self).__name__:
            cls = type(self)
        else:  # the package root exports every algorithm; looked up by name, not imported here
            cls = getattr(importlib.import_module("sb3_marl_gnn"), str(name), None)
        if cls is None or not hasattr(cls, "load"):
            raise ValueError(f"opponent file {str(opponent)!r} holds a {name!r} model, which this library cannot load")
        return cls.load(path, device="cpu")

    def _opponent_drivers(self) -> dict[str, TeamDriver]:
        """Drivers of the teams that do not learn (built on first use when the model has no env)."""
        drivers = self.__dict__.get("_drivers") or {}
        if not drivers and len(self.learning_teams) < len(self._team_sizes):
            config = DefenceConfig.from_kwargs(**{f"n_{t}": s for t, s in self._team_sizes.items()})
            drivers = {t: make_driver(t, self._resolve_opponent(self.opponent), config, type(self))
                       for t in self._team_sizes if t not in self.learning_teams}
            self._drivers = drivers
        return drivers

    def _rows_layout(self, n_rows: int) -> tuple[TeamLayout, np.ndarray]:
        """The copy-major layout of ``n_rows`` rows and each row's drone index within its team (cached)."""
        n_agents = sum(self._team_sizes.values())
        copies = n_rows // n_agents
        cache = self.__dict__.setdefault("_layout_cache", {})
        if copies not in cache:
            layout = TeamLayout.copy_major(copies, self._team_sizes)
            drone = np.tile(np.concatenate([np.arange(s) for s in self._team_sizes.values()]), copies)
            cache[copies] = (layout, drone)
        return cache[copies]

    def _drive_opponents(self, actions: np.ndarray, raw_obs: np.ndarray, layout: TeamLayout,
                         row_drone: np.ndarray) -> np.ndarray:
        """Overwrite the rows of non-learning teams with their drivers' actions (in place)."""
        for team, driver in self._opponent_drivers().items():
            rows = layout.rows[team].reshape(-1)
            actions[rows] = driver.act(raw_obs[rows], row_drone[rows])
        return actions

    # ------------------------------------------------------------ predict
    def _learning_actions(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        """Hook: actions ``(n_rows, A)`` of the learning teams' rows (other rows: anything)."""
        raise NotImplementedError

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[Any, None]:
        """Actions for all VecEnv rows ``(n_rows, D) -> (n_rows, 3)``, or for one PettingZoo observation
        dict ``{agent: obs} -> {agent: action}``. Teams that do not learn are driven by the opponent.

        Raises:
            ValueError: for a dict missing an agent, or rows that are not whole games.
        """
        if isinstance(observation, dict):
            agents = [f"{t}_{i}" for t, size in self._team_sizes.items() for i in range(size)]
            missing = [a for a in agents if a not in observation]
            if missing:
                raise ValueError(f"predict needs an observation for every agent; missing {missing}")
            rows = np.stack([np.asarray(observation[a], dtype=np.float32) for a in agents])
            actions = self._predict_rows(rows, deterministic)
            return {a: actions[i] for i, a in enumerate(agents)}, None
        obs = np.asarray(observation, dtype=np.float32)
        n_agents = sum(self._team_sizes.values())
        if obs.ndim != 2 or obs.shape[0] % n_agents or obs.shape[1:] != self.observation_space.shape:
            raise ValueError(f"predict takes VecEnv rows of shape (k * {n_agents}, {self.observation_space.shape[0]}) "
                             f"or a PettingZoo observation dict, got shape {obs.shape}")
        return self._predict_rows(obs, deterministic), None

    def _predict_rows(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        self.policy.set_training_mode(False)
        actions = self._learning_actions(obs, deterministic)
        layout, row_drone = self._rows_layout(len(obs))
        return self._drive_opponents(actions, obs, layout, row_drone)

    # ------------------------------------------------------------ set_env / weights
    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """Train or act on another VecEnv of the same teams and spaces (its number of copies may differ).

        Raises:
            ValueError: for an env without ``team_layout`` or with other team sizes.
        """
        check_team_env(env, "set_env")
        if dict(env.team_layout.team_sizes) != self._team_sizes:
            raise ValueError(f"the model was built for teams {self._team_sizes}, the env has "
                             f"{dict(env.team_layout.team_sizes)}")
        self.n_envs = env.num_envs  # the team buffers are rebuilt for the new number of copies
        super().set_env(env, force_reset)  # type: ignore[misc]
        self._setup_env_parts(env)

    def _setup_env_parts(self, env: Any) -> None:
        self._setup_team_parts(env)

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto",
                       allow_pickle: bool = False) -> None:
        """Load weights from a dict of state dicts (as ``get_parameters`` returns) or a model file (read
        safely: nothing is unpickled unless ``allow_pickle``).

        Raises:
            ValueError: when weights are missing or do not fit (including the value-normalisation state).
        """
        if isinstance(load_path_or_dict, dict):
            params, where = load_path_or_dict, "the given parameters"
        else:
            _, params, _ = load_zip(load_path_or_dict, allow_pickle=allow_pickle, device="cpu")
            where = str(load_path_or_dict)
        load_state_dicts(self, params, where, exact_match=exact_match)

    # ------------------------------------------------------------ statistics
    def _reset_team_stats(self) -> None:
        self._team_stats = {t: deque(maxlen=self._stats_window_size) for t in self._team_sizes}

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)  # type: ignore[misc]
        if dones is None or not hasattr(self, "_first_rows"):
            return
        for row in np.flatnonzero(dones).tolist():
            stats = infos[row].get("episode_team")
            if stats is None:
                continue
            for team, firsts in self._first_rows.items():
                if row in firsts:  # one record per team and episode
                    self._team_stats[team].append(stats)

    def team_statistics(self) -> dict[str, dict[str, float]]:
        """Mean win rate, exit rate and collisions per drone of each team over recent episodes."""
        out = {}
        for team, records in self._team_stats.items():
            out[team] = {
                "win_rate": safe_mean([r["win"] for r in records]),
                "exit_rate": safe_mean([r["exit"] for r in records]),
                "collisions_opponents": safe_mean([r["collisions_opponents"] for r in records]),
                "episodes": float(len(records)),
            }
        return out

    def _record_team_statistics(self) -> None:
        for team, stats in self.team_statistics().items():
            if stats["episodes"]:
                self.logger.record(f"{team}/win_rate", stats["win_rate"])
                self.logger.record(f"{team}/exit_rate", stats["exit_rate"])
                self.logger.record(f"{team}/collisions_opponents_per_drone", stats["collisions_opponents"])
