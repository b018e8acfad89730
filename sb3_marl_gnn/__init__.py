"""sb3_marl_gnn: multi-agent RL with graph-neural-network critics for Stable-Baselines3."""

from .vec import make_defence_vec_env

__version__ = "0.1.0"

__all__ = ["make_defence_vec_env", "__version__"]
