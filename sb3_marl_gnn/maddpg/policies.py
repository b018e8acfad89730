"""Policy aliases of MADDPG: the graph critic (default) and the feed-forward ablation."""

from ..common.policies import GnnCriticPolicy, MlpCriticPolicy, MultiTeamPolicy

__all__ = ["GnnCriticPolicy", "MlpCriticPolicy", "MultiTeamPolicy"]
