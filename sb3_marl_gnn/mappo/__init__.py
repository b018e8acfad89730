"""MAPPO: PPO with decentralised Gaussian actors and a centralised (graph) value per team."""

from .algo import MAPPO
from .policies import GnnCriticPolicy, MAPPOPolicy, MlpCriticPolicy, ValueNorm

__all__ = ["MAPPO", "GnnCriticPolicy", "MAPPOPolicy", "MlpCriticPolicy", "ValueNorm"]
