"""The projection P_Omega: the nearest plan that satisfies every DESIGN.md constraint.

``project(scn, X, method=...)`` with X (N, H, 2) or a batch (K, N, H, 2) [m] returns a
``ProjectionResult``: positions of the same shape, one ``Certificate`` per sample, and
``feasible`` -- True only when every sample passes ``pdmsim.constraints.check`` both with
the agent radii inflated by the (effective) margin and as given, continuous time included.

Methods: ``newton`` (an augmented Lagrangian over every row, inner problems by semismooth
Newton on a sparse LDL^T: the fast one), ``alm`` (the paper's augmented Lagrangian, ProxQP
inner QPs), ``scp`` (sequential convex programming, the same QPs with hard half-planes),
``ipopt`` (the exact non-convex problem through CasADi/IPOPT, the reference peer), and
``hybrid`` (the default: ``newton``, then ``ipopt`` with the time left where it fails).
"""
from __future__ import annotations

from .api import DEFAULT_METHOD, METHODS, Certificate, ProjectionResult, project

__all__ = ["project", "ProjectionResult", "Certificate", "METHODS", "DEFAULT_METHOD"]
