"""sb3_marl_gnn: multi-agent RL with graph-neural-network critics for Stable-Baselines3."""

__version__ = "0.1.0"

from .common.evaluation import evaluate_teams  # noqa: E402
from .maddpg import MADDPG  # noqa: E402
from .vec import make_defence_vec_env  # noqa: E402

__all__ = ["MADDPG", "evaluate_teams", "make_defence_vec_env", "__version__"]
