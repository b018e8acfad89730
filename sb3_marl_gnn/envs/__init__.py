"""The area-defence game: config, batched core, PettingZoo env, heuristics."""

from . import defence_v0
from .config import DefenceConfig
from .core import OUTCOMES, DefenceCore, ObservationLayout

__all__ = ["DefenceConfig", "DefenceCore", "ObservationLayout", "OUTCOMES", "defence_v0"]
