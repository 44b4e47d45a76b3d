"""PD-plus-feedforward tracking of a plan's waypoints, vectorised over agents.

The reference. A plan (N, H, 2) means: agent i moves in a straight line at constant speed from
waypoint h to h+1 during [h dt, (h+1) dt], rests at its start before t = 0 and at its goal
after T = (H-1) dt (DESIGN.md). That polyline p_lin(t) is what ``pdmsim check`` verified, but
its velocity jumps at every waypoint, which no force-limited robot can follow. The tracker's
reference is therefore p_lin averaged over a short sliding window of ``blend`` seconds
(a box filter, a time-centred moving average):

    p_ref(t) = (1/tau) * integral of p_lin over [t - tau/2, t + tau/2],   tau = blend

It is C1: v_ref(t) = (p_lin(t + tau/2) - p_lin(t - tau/2)) / tau is continuous and the
acceleration is piecewise constant, dv / tau during the tau seconds around a waypoint where the
velocity changes by dv. With tau <= dt each window holds at most one waypoint, and the
deviation from the polyline is largest at the waypoint itself:

    |p_ref(t) - p_lin(t)| <= |dv| tau / 8 <= 2 vmax tau / 8 = vmax tau / 4

(|dv| <= 2 vmax: a full-speed U-turn; a right-angle turn gives sqrt(2) vmax). p_ref stays in
the convex hull of the polyline over the window, so the blend rounds each corner inwards by at
most that much and never leaves the segment's neighbourhood.

The controller. Force = m a_ff + kp (p_ref - p) + kd (v_ref - v), clipped per axis to
+-fmax. With ``sim_dt = h`` the feedforward is *discretely exact* for MuJoCo's semi-implicit
Euler step (v+ = v + h F/m, q+ = q + h v+, no joint damping): sampling p_ref on the step grid,
v_ref(t) = (p_ref(t) - p_ref(t - h)) / h and a_ff(t) = (p_ref(t + h) - 2 p_ref(t) + p_ref(t - h)) / h^2
put q exactly (to rounding) on p_ref at every step, so in free motion the PD terms do nothing
and the only tracking error is the blend's deviation. The gains (omega = 100 rad/s,
critically damped; omega h = 0.2 at h = 2 ms) reject disturbances such as contacts.
Without ``sim_dt`` the continuous v_ref, a_ref are used (O(h) error).

The bound. For a plan that keeps the speed limit, simulated with the default blend:

    max_t |p(t) - p_lin(t)| <= tracking_error_bound(vmax) = vmax * tau / 4 + SERVO_MARGIN

``TRACKING_ERROR_BOUND`` is its value at vmax = 1 m/s (2.1 mm): valid for every plan at the
project's scales (vmax <= 1 m/s, dt >= blend). The force limit :func:`force_limit` leaves
FORCE_HEADROOM over the largest feedforward such a plan needs (m * 2 vmax / tau), so the
motors never saturate on it.
"""
from __future__ import annotations

import numpy as np

BLEND_S = 0.008          # s: the smoothing window tau (4 simulation steps of 2 ms)
OMEGA = 100.0            # rad/s: closed-loop natural frequency of the PD terms
ZETA = 1.0               # damping ratio
SERVO_MARGIN = 1e-4      # m: rounding and sampling allowance on top of the blend deviation
FORCE_HEADROOM = 1.5     # force limit / largest feedforward a speed-feasible plan needs


def blend_time(dt: float, blend_s: float = BLEND_S) -> float:
    """The window actually used: ``blend_s``, shortened to ``dt`` so windows never overlap."""
    return float(min(blend_s, dt))


def tracking_error_bound(vmax, dt: float = np.inf, blend_s: float = BLEND_S):
    """Upper bound [m] on |p(t) - p_lin(t)| for a plan within speed limit ``vmax`` [m/s]."""
    return np.asarray(vmax, dtype=float) * blend_time(dt, blend_s) / 4 + SERVO_MARGIN


TRACKING_ERROR_BOUND = float(tracking_error_bound(1.0))  # m, for vmax <= 1 m/s


def force_limit(mass, vmax, blend_s: float = BLEND_S) -> np.ndarray:
    """(N,) per-axis force limit [N]: FORCE_HEADROOM x the U-turn feedforward m 2 vmax / tau."""
    return FORCE_HEADROOM * np.asarray(mass, dtype=float) * 2 * np.asarray(vmax, dtype=float) / blend_s


class Tracker:
    """Tracks ``ref`` (N, H, 2) [m], waypoints every ``dt`` [s], for agents of ``mass`` (N,) [kg].

    ``kp`` [N/m], ``kd`` [N s/m]: scalars or (N,); default mass * OMEGA^2 and
    2 ZETA mass OMEGA. ``fmax`` [N]: per-axis force limit, scalar or (N,).
    ``sim_dt`` [s]: the simulation step; when given, the feedforward is discretely exact for it
    (see the module docstring). ``feedforward=False`` drops m a_ff and uses v_ref = 0 in the
    damping term, leaving a plain PD on position (a deliberately worse controller for tests).
    """

    def __init__(self, ref: np.ndarray, dt: float, mass, kp=None, kd=None, fmax=np.inf, *,
                 blend_s: float = BLEND_S, sim_dt: float | None = None, feedforward: bool = True):
        ref = np.asarray(ref, dtype=float)
        if ref.ndim != 3 or ref.shape[2] != 2 or ref.shape[1] < 2:
            raise ValueError(f"ref: expected shape (N, H>=2, 2), got {ref.shape}")
        n, h, _ = ref.shape
        self.ref = ref
        self.dt = float(dt)
        self.n_agents, self.horizon = n, h
        self.duration = (h - 1) * self.dt
        self.blend = blend_time(self.dt, blend_s)
        self.sim_dt = None if sim_dt is None else float(sim_dt)
        self.feedforward = bool(feedforward)
        col = lambda x: np.broadcast_to(np.asarray(x, dtype=float), (n,)).reshape(n, 1).copy()
        self.mass = col(mass)
        self.kp = col(self.mass[:, 0] * OMEGA**2 if kp is None else kp)
        self.kd = col(2 * ZETA * self.mass[:, 0] * OMEGA if kd is None else kd)
        self.fmax = col(fmax)
        # polyline pieces, time-major so that indexing by segment gives (K, N, 2) directly:
        # waypoints (H, N, 2), segment velocities (H-1, N, 2), antiderivative at knots (H, N, 2)
        self._w = np.ascontiguousarray(np.swapaxes(ref, 0, 1))
        self._vseg = np.diff(self._w, axis=0) / self.dt
        area = 0.5 * self.dt * (self._w[1:] + self._w[:-1])
        self._cum = np.concatenate([np.zeros((1, n, 2)), np.cumsum(area, axis=0)], axis=0)

    # ------------------------------------------------------------------ the plan's polyline
    def _piece(self, t: np.ndarray):
        """Segment index (K,) and time into it (K, 1, 1) clipped to [0, dt], for times t (K,)."""
        idx = np.clip(np.floor(t / self.dt).astype(np.int64), 0, self.horizon - 2)
        u = np.clip(t - idx * self.dt, 0.0, self.dt)
        return idx, u[:, None, None]

    def polyline(self, t) -> np.ndarray:
        """p_lin at times t: (N, 2) for a scalar t, (K, N, 2) for t of shape (K,)."""
        return self._shape(self._polyline(np.atleast_1d(np.asarray(t, dtype=float))), t)

    def _polyline(self, t1: np.ndarray) -> np.ndarray:
        idx, u = self._piece(t1)
        return self._w[idx] + u * self._vseg[idx]

    def _velocity_lin(self, t1: np.ndarray) -> np.ndarray:
        idx, _ = self._piece(t1)
        inside = ((t1 >= 0) & (t1 < self.duration))[:, None, None]
        return np.where(inside, self._vseg[idx], 0.0)

    def _antiderivative(self, s: np.ndarray) -> np.ndarray:
        """(K, N, 2) integral of p_lin from 0 to s (K,) (s may be < 0 or > T)."""
        idx, u = self._piece(s)
        S = self._cum[idx] + u * (self._w[idx] + 0.5 * u * self._vseg[idx])
        S += self._w[0] * np.minimum(s, 0.0)[:, None, None]
        S += self._w[-1] * np.maximum(s - self.duration, 0.0)[:, None, None]
        return S

    def _position(self, t1: np.ndarray) -> np.ndarray:
        """(K, N, 2) blended reference position at times t1 (K,)."""
        tau = self.blend
        return (self._antiderivative(t1 + tau / 2) - self._antiderivative(t1 - tau / 2)) / tau

    # ------------------------------------------------------------------ the blended reference
    def reference(self, t):
        """(p, v, a) of the blended reference at t: each (N, 2), or (K, N, 2) for t (K,)."""
        t1 = np.atleast_1d(np.asarray(t, dtype=float))
        tau = self.blend
        p = self._position(t1)
        v = (self._polyline(t1 + tau / 2) - self._polyline(t1 - tau / 2)) / tau
        a = (self._velocity_lin(t1 + tau / 2) - self._velocity_lin(t1 - tau / 2)) / tau
        return self._shape(p, t), self._shape(v, t), self._shape(a, t)

    def schedule(self, t):
        """(p_ref, v_ref, a_ff) that :meth:`control` uses at t (discretely exact with sim_dt)."""
        t1 = np.atleast_1d(np.asarray(t, dtype=float))
        if self.sim_dt is None:
            p, v, a = self.reference(t1)
        else:
            h = self.sim_dt
            p_prev, p, p_next = (self._position(t1 + s) for s in (-h, 0.0, h))
            v = (p - p_prev) / h
            a = (p_next - 2 * p + p_prev) / h**2
        if not self.feedforward:
            v, a = np.zeros_like(v), np.zeros_like(a)
        return self._shape(p, t), self._shape(v, t), self._shape(a, t)

    def bias(self, t) -> np.ndarray:
        """F0(t) with ``control(t, p, v) == clip(F0(t) - kp p - kd v)``: (N, 2) or (K, N, 2).

        Lets a simulation loop precompute everything that does not depend on the state.
        """
        return self.bias_from(*self.schedule(t))

    def bias_from(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """F0 from a :meth:`schedule` result (p, v, a), each (..., N, 2)."""
        return self.mass * a + self.kp * p + self.kd * v

    def control(self, t: float, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N, 2) forces [N] for positions p (N, 2) [m] and velocities v (N, 2) [m/s] at time t."""
        f = self.bias(float(t)) - self.kp * p - self.kd * v
        return np.clip(f, -self.fmax, self.fmax)

    @staticmethod
    def _shape(x: np.ndarray, t) -> np.ndarray:
        return x[0] if np.ndim(t) == 0 else x
