"""Vectorised envs: the fast batched VecEnv, the SuperSuit adapter and the row layout."""

from ..common.layout import TeamLayout
from .defence_vec_env import DefenceVecEnv, make_defence_vec_env
from .supersuit import from_supersuit

__all__ = ["DefenceVecEnv", "TeamLayout", "from_supersuit", "make_defence_vec_env"]
