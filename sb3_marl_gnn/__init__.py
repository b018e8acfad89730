"""sb3_marl_gnn: multi-agent RL with graph-neural-network critics for Stable-Baselines3."""

from .common.evaluation import evaluate_teams
from .maddpg import MADDPG
from .maddpgv2 import MADDPGv2
from .mappo import MAPPO
from .vec import make_defence_vec_env
from .version import __version__

__all__ = ["MADDPG", "MADDPGv2", "MAPPO", "evaluate_teams", "make_defence_vec_env", "__version__"]
