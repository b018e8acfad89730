"""Parts shared by the algorithms: team policies, the team replay buffer, opponents, evaluation, safe saving."""

from .evaluation import evaluate_teams, format_table
from .team_buffer import TeamReplayBuffer, TeamSamples

__all__ = ["TeamReplayBuffer", "TeamSamples", "evaluate_teams", "format_table"]
