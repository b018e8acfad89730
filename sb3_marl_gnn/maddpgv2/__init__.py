"""MADDPGv2: goal-conditioned MADDPG with multi-agent hindsight replay and an Elo goal curriculum."""

from .algo import MADDPGv2
from .policies import GoalGnnCriticPolicy, GoalMlpCriticPolicy, GoalMultiTeamPolicy, GoalTeamPolicy

__all__ = ["MADDPGv2", "GoalGnnCriticPolicy", "GoalMlpCriticPolicy", "GoalMultiTeamPolicy", "GoalTeamPolicy"]
