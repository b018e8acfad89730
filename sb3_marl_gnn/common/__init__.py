"""The multi-team base every algorithm mixes in, the row layout, the team replay buffer, opponents,
evaluation and safe saving (``docs/design.md``). Nothing here imports an algorithm folder."""

from .evaluation import evaluate_teams, format_table
from .layout import TeamLayout
from .multi_team import MultiTeamMixin
from .team_buffer import TeamReplayBuffer, TeamSamples

__all__ = ["MultiTeamMixin", "TeamLayout", "TeamReplayBuffer", "TeamSamples", "evaluate_teams", "format_table"]
