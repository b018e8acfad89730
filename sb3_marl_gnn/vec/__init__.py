"""Vectorised envs: the fast batched VecEnv, the SuperSuit adapter and the row layout."""

from .defence_vec_env import DefenceVecEnv, make_defence_vec_env
from .layout import TEAMS, TeamLayout
from .supersuit import from_supersuit

__all__ = ["DefenceVecEnv", "TEAMS", "TeamLayout", "from_supersuit", "make_defence_vec_env"]
