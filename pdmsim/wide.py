"""The ``wide`` family: a broad training distribution for the diffusion model.

One seeded draw (``build(rng, n, m)``, registered in ``pdmsim.generators``) picks, in order:

- the workspace: the longer side L log-uniform in [1, 4] m; square with probability 1/2,
  else the shorter side is L / U(1, 2) (which side is longer is drawn too);
- the agents: N (when not given) log-uniform over 2-64; radii 1-6 % of L, one radius for
  all agents with probability 1/2, else each agent's own within +-40 % of a drawn typical
  radius; the typical radius shrinks (to 1 % of L at least) until the discs cover at most
  ``MAX_AGENT_COVER`` of the workspace; speeds vmax = L x U(0.4, 0.6) m/s, shared or per
  agent (probability 1/2 each), amax = ``AMAX_PER_VMAX`` x vmax as in every family;
- the cylinders: M (when not given) uniform over 0-40; radii within +-40 % of a typical
  radius drawn log-uniform in 2-15 % of L (clipped to that range); placed uniformly or
  (probability 1/2) in 1-4 Gaussian clusters of spread 0.08-0.2 L; cylinders past
  ``MAX_OBSTACLE_COVER`` of the workspace area (summed discs) are dropped, so M can come
  out below the requested count;
- start/goal pairs as the other random families place them (``MARGIN`` free around every
  endpoint, start-goal distance >= 0.3 x the shorter side, every agent alone solvable with
  the generators' slack over its budget (H - 1) vmax dt).

H = 64 waypoints, dt = 0.1 s (the budget is 6.3 vmax, 2.5-3.8 L).
"""
from __future__ import annotations

import math

import numpy as np

MAX_AGENTS = 64
MAX_OBSTACLES = 40
MAX_AGENT_COVER = 0.04  # summed agent disc area / workspace area
MAX_OBSTACLE_COVER = 0.25  # summed cylinder disc area / workspace area


def _log_uniform(rng, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def build(rng: np.random.Generator, n: int | None, m: int | None, place_agents):
    """One draw of the family (module docstring): the parts of a ``Scenario`` or None when
    the agents could not be placed (the caller redraws). ``place_agents(rng, workspace,
    centers, radii_obstacles, radii, vmax, min_dist)`` is the generators' start/goal placement
    (it returns the parts or None)."""
    big = _log_uniform(rng, 1.0, 4.0)
    small = big if rng.uniform() < 0.5 else big / rng.uniform(1.0, 2.0)
    w, h = (big, small) if rng.uniform() < 0.5 else (small, big)
    ws = np.array([[0.0, 0.0], [w, h]])
    area = w * h
    if n is None:
        n = int(min(MAX_AGENTS, math.floor(_log_uniform(rng, 2.0, MAX_AGENTS + 1.0))))
    if m is None:
        m = int(rng.integers(0, MAX_OBSTACLES + 1))

    typical = rng.uniform(0.01, 0.06) * big
    spread = np.ones(n) if rng.uniform() < 0.5 else rng.uniform(0.6, 1.4, n)
    cover = math.pi * np.sum((typical * spread) ** 2) / area
    if cover > MAX_AGENT_COVER:
        typical *= math.sqrt(MAX_AGENT_COVER / cover)
    radii = np.clip(typical * spread, 0.01 * big, 0.06 * big)
    vmax = big * (np.full(n, rng.uniform(0.4, 0.6)) if rng.uniform() < 0.5 else rng.uniform(0.4, 0.6, n))

    rho_typ = _log_uniform(rng, 0.02, 0.15) * big
    orad = np.clip(rho_typ * rng.uniform(0.6, 1.4, m), 0.02 * big, 0.15 * big)
    orad = np.minimum(orad, 0.45 * min(w, h))
    keep = np.cumsum(math.pi * orad**2) <= MAX_OBSTACLE_COVER * area
    orad = orad[keep]
    k = len(orad)
    lo, hi = orad[:, None], np.array([w, h])[None] - orad[:, None]
    if k and rng.uniform() < 0.5:  # clustered
        n_cl = int(rng.integers(1, 5))
        centres = rng.uniform([0.0, 0.0], [w, h], (n_cl, 2))
        sd = rng.uniform(0.08, 0.2) * big
        oc = centres[rng.integers(0, n_cl, k)] + rng.normal(0.0, sd, (k, 2))
        oc = np.clip(oc, lo, hi)
    else:
        oc = rng.uniform(lo, hi, (k, 2)) if k else np.zeros((0, 2))
    return place_agents(rng, ws, oc, orad, radii, vmax, min_dist=0.3 * min(w, h))
