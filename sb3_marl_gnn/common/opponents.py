"""Drivers for a team that does not learn: the scripted heuristic or a frozen, saved model."""

from __future__ import annotations

import pathlib
from typing import Any, Protocol

import numpy as np
import torch as th

from ..envs.config import DefenceConfig
from ..envs.heuristics import passive, scripted_actions


class TeamDriver(Protocol):
    """Anything that maps a team's observation rows to actions."""

    def act(self, obs: np.ndarray, drone: np.ndarray) -> np.ndarray:
        """Actions ``(N, 3)`` for observations ``(N, D)`` of the team's drones ``drone`` ``(N,)``."""


class HeuristicDriver:
    """The scripted policy of ``team`` (see :mod:`sb3_marl_gnn.envs.heuristics`)."""

    kind = "heuristic"

    def __init__(self, team: str, config: DefenceConfig) -> None:
        self.team, self.config = team, config

    def act(self, obs: np.ndarray, drone: np.ndarray) -> np.ndarray:
        return scripted_actions(self.team, obs, self.config)


class PassiveDriver:
    """A team that does nothing (zero force, claims no opponents): the easiest opponent."""

    kind = "passive"

    def __init__(self, team: str, config: DefenceConfig) -> None:
        self.team, self.config = team, config

    def act(self, obs: np.ndarray, drone: np.ndarray) -> np.ndarray:
        return passive(obs, self.config)


class ModelDriver:
    """The deterministic actors of ``team`` in a trained model (a frozen opponent)."""

    kind = "model"

    def __init__(self, team: str, model: Any) -> None:
        policy = getattr(model, "policy", None)
        if policy is None or team not in getattr(policy, "teams", {}):
            raise ValueError(f"the opponent model has no actors for team {team!r}; it must have been trained "
                             f"with {team!r} in learning_teams")
        self.team, self.model = team, model

    def act(self, obs: np.ndarray, drone: np.ndarray) -> np.ndarray:
        policy = self.model.policy
        with th.no_grad():
            obs_t = th.as_tensor(obs, dtype=th.float32, device=policy.device)
            drone_t = th.as_tensor(drone, device=policy.device)
            return policy.team_actions(self.team, obs_t, drone_t).cpu().numpy()


def make_driver(team: str, opponent: Any, config: DefenceConfig, model_class: Any) -> TeamDriver:
    """Build the driver of a non-learning ``team`` from ``"heuristic"``, ``"passive"``, a model file path,
    a loaded model, or any object with an ``act(obs, drone)`` method."""
    if isinstance(opponent, str) and opponent == "heuristic":
        return HeuristicDriver(team, config)
    if isinstance(opponent, str) and opponent == "passive":
        return PassiveDriver(team, config)
    if isinstance(opponent, (str, pathlib.Path)):
        path = pathlib.Path(opponent)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise ValueError(f"opponent {str(opponent)!r} is neither 'heuristic', 'passive' nor an existing model file")
        return ModelDriver(team, model_class.load(path, device="cpu"))
    if hasattr(opponent, "policy"):
        return ModelDriver(team, opponent)
    if hasattr(opponent, "act"):
        return opponent
    raise ValueError(f"opponent must be 'heuristic', 'passive', a saved model's path or a loaded model, "
                     f"got {opponent!r}")
