"""The projection P_Omega: the nearest plan to an input that satisfies every constraint the
referee checks, found by local optimisation.

``project(scn, X, method=...)`` with X (N, H, 2) or a batch (K, N, H, 2) [m] returns a
``ProjectionResult``: positions of the same shape, one ``Certificate`` per sample (the
referee's verdict with the margins, continuous time included, the start it came from, whether
the time limit cut it), and ``feasible`` -- True only when every sample passes.

Methods (``methods.py``, one class each): ``newton`` (an augmented Lagrangian over every row,
inner problems by semismooth Newton on a sparse LDL^T: the fast one), ``alm`` (the paper's
augmented Lagrangian, ProxQP inner QPs), ``scp`` (sequential convex programming, the same QPs
with hard half-planes), ``ipopt`` (the exact non-convex problem through CasADi/IPOPT, the
reference peer), and ``hybrid`` (the default: ``newton``, then ``ipopt`` where it fails).
The projection never changes a route; ``planners.repair`` adds re-routed and prioritized starts.
"""
from __future__ import annotations

from .api import DEFAULT_METHOD, METHODS, Certificate, ProjectionResult, project

__all__ = ["project", "ProjectionResult", "Certificate", "METHODS", "DEFAULT_METHOD"]
