"""``PlanOutcome``: what every planner returns (a leaf module: it imports nothing of the project).

Planners, the registry and the commands all exchange this one type, so none of them needs to
import another to name it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PlanOutcome:
    """trajectories: (N, H, 2) positions [m], or None when the planner found nothing it would
    vouch for; info: the planner's record (JSON-serialisable)."""

    trajectories: np.ndarray | None
    info: dict = field(default_factory=dict)
