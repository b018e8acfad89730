"""MADDPG with centralised team critics."""

from .algo import MADDPG
from .policies import GnnCriticPolicy, MlpCriticPolicy, MultiTeamPolicy

__all__ = ["MADDPG", "GnnCriticPolicy", "MlpCriticPolicy", "MultiTeamPolicy"]
