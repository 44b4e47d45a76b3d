"""PD-plus-feedforward tracking of a plan's waypoints, vectorised over agents.

The reference. A plan (N, H, 2) means: agent i moves in a straight line at constant speed from
waypoint h to h+1 during [h dt, (h+1) dt], rests at its start before t = 0 and at its goal
after T = (H-1) dt (docs/formats.md). That polyline p_lin(t) is what ``pdmsim check`` verified, but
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

The controller. Per axis, with e = p_ref - p,

    Force = m a_ff + kd (v_ref - v) + sign(e) min(kp |e|, kd sqrt(2 a_c |e|)),   a_c = CORRECTION_SHARE fmax / m

clipped to +-fmax. For small errors (|e| < 2 a_c kd^2 / kp^2: 0.13 m without amax, 1.8 mm
at amax = 2 m/s^2) it is the PD m a_ff + kp e + kd (v_ref - v). For larger ones the position
term asks for a correcting velocity sqrt(2 a_c |e|), the speed from which a_c, half the
motor's reach, still stops the robot on the reference: a saturated linear PD would instead
brake too late and swing about the reference (a 0.3 m limit cycle after a full-speed U-turn
at 3 N), whereas this one catches up and settles. With ``sim_dt = h`` the feedforward is *discretely exact* for MuJoCo's semi-implicit
Euler step (v+ = v + h F/m, q+ = q + h v+, no joint damping): sampling p_ref on the step grid,
v_ref(t) = (p_ref(t) - p_ref(t - h)) / h and a_ff(t) = (p_ref(t + h) - 2 p_ref(t) + p_ref(t - h)) / h^2
put q exactly (to rounding) on p_ref at every step, so in free motion the PD terms do nothing
and the only tracking error is the blend's deviation. The gains (omega = 100 rad/s,
critically damped; omega h = 0.2 at h = 2 ms) reject disturbances such as contacts.
Without ``sim_dt`` the continuous v_ref, a_ref are used (O(h) error).

The window, per agent. An agent without ``amax`` (the paper's velocity-only setting) gets
tau = ``BLEND_S`` (8 ms): any speed-feasible plan is followed within vmax tau / 4, but a
full-speed U-turn then asks for 2 vmax / tau (125 m/s^2 at 0.5 m/s), far beyond a real robot.
An agent with ``amax`` gets tau = dt: the plan keeps |dv| <= amax dt at every waypoint
(the referee's acceleration family, at rest at both ends), so the blended reference's
acceleration |dv| / tau never exceeds amax, and its deviation is |dv| dt / 8 <= amax dt^2 / 8
(2.5 mm at amax = 2 m/s^2, dt = 0.1 s). tau = dt is the only window that gives both: a
shorter one asks for more than amax, a longer one would let two waypoints share a window.

The bound. For a plan that keeps the agent's limits, simulated with the default windows:

    max_t |p(t) - p_lin(t)| <= tracking_error_bound = min(amax dt, 2 vmax) tau / 8 + SERVO_MARGIN

(tau = dt with amax; without it, amax = inf and tau = BLEND_S: vmax tau / 4 + SERVO_MARGIN).
``TRACKING_ERROR_BOUND`` is its value at vmax = 1 m/s without amax (2.1 mm). The force limit
:func:`force_limit` is FORCE_HEADROOM x the largest feedforward such a plan needs per axis:
m amax with amax (1.5 x 1 kg x 2 m/s^2 = 3 N for the generated robots), m 2 vmax / tau without.
The headroom is what the PD terms may add on top (nothing in free motion: the feedforward is
exact); a plan that asks for more (one that breaks amax) saturates the motors and is followed
late, which ``pdmsim.execute`` reports as a lost plan.
"""
from __future__ import annotations

import numpy as np

BLEND_S = 0.008          # s: the smoothing window tau (4 simulation steps of 2 ms)
OMEGA = 100.0            # rad/s: closed-loop natural frequency of the PD terms
ZETA = 1.0               # damping ratio
SERVO_MARGIN = 1e-4      # m: rounding and sampling allowance on top of the blend deviation
FORCE_HEADROOM = 1.5     # force limit / largest feedforward a plan within the limits needs
CORRECTION_SHARE = 0.5   # of the motor's acceleration: what the large-error correction plans to brake with


def blend_time(dt: float, blend_s: float = BLEND_S, amax=None):
    """The window actually used [s]: ``dt`` for an agent with a finite ``amax``, else
    ``blend_s`` shortened to ``dt`` so windows never overlap. A float without ``amax``, else
    an array shaped like ``amax``."""
    if amax is None:
        return float(min(blend_s, dt))
    return np.where(np.isfinite(np.asarray(amax, dtype=float)), float(dt), min(blend_s, dt))


def tracking_error_bound(vmax, dt: float = np.inf, blend_s: float = BLEND_S, amax=None):
    """Upper bound [m] on |p(t) - p_lin(t)| for a plan within speed limit ``vmax`` [m/s] and,
    where given and finite, acceleration limit ``amax`` [m/s^2] (module docstring)."""
    vmax = np.asarray(vmax, dtype=float)
    if amax is None:
        return vmax * blend_time(dt, blend_s) / 4 + SERVO_MARGIN
    amax = np.asarray(amax, dtype=float)
    dv = np.minimum(amax * (dt if np.isfinite(dt) else np.inf), 2 * vmax)
    return dv * blend_time(dt, blend_s, amax) / 8 + SERVO_MARGIN


TRACKING_ERROR_BOUND = float(tracking_error_bound(1.0))  # m, for vmax <= 1 m/s without amax


def force_limit(mass, vmax, blend_s: float = BLEND_S, amax=None) -> np.ndarray:
    """(N,) per-axis force limit [N]: FORCE_HEADROOM x the largest feedforward of a plan
    within the limits: m amax for an agent with amax, else the U-turn's m 2 vmax / tau."""
    mass, vmax = np.asarray(mass, dtype=float), np.asarray(vmax, dtype=float)
    uturn = FORCE_HEADROOM * mass * 2 * vmax / blend_s
    if amax is None:
        return uturn
    amax = np.broadcast_to(np.asarray(amax, dtype=float), np.broadcast(mass, vmax).shape)
    return np.where(np.isfinite(amax), FORCE_HEADROOM * mass * np.where(np.isfinite(amax), amax, 0.0), uturn)


class Tracker:
    """Tracks ``ref`` (N, H, 2) [m], waypoints every ``dt`` [s], for agents of ``mass`` (N,) [kg].

    ``kp`` [N/m], ``kd`` [N s/m]: scalars or (N,); default mass * OMEGA^2 and
    2 ZETA mass OMEGA. ``fmax`` [N]: per-axis force limit, scalar or (N,).
    ``sim_dt`` [s]: the simulation step; when given, the feedforward is discretely exact for it
    (see the module docstring). ``amax`` (N,) [m/s^2], inf where absent: agents with a finite
    one get the window tau = dt (``blend_time``); ``blend`` is the (N,) windows. ``feedforward=False`` drops m a_ff and uses v_ref = 0 in the
    damping term, leaving a plain PD on position (a deliberately worse controller for tests).
    """

    def __init__(self, ref: np.ndarray, dt: float, mass, kp=None, kd=None, fmax=np.inf, *,
                 blend_s: float = BLEND_S, sim_dt: float | None = None, feedforward: bool = True,
                 amax=None):
        ref = np.asarray(ref, dtype=float)
        if ref.ndim != 3 or ref.shape[2] != 2 or ref.shape[1] < 2:
            raise ValueError(f"ref: expected shape (N, H>=2, 2), got {ref.shape}")
        n, h, _ = ref.shape
        self.ref = ref
        self.dt = float(dt)
        self.n_agents, self.horizon = n, h
        self.duration = (h - 1) * self.dt
        self.blend = np.broadcast_to(np.asarray(blend_time(
            self.dt, blend_s, np.full(n, np.inf) if amax is None else amax), float), (n,)).copy()
        self._ar = np.arange(n)
        # agents by window: [(tau, agents)], agents None when every agent has this window
        taus = np.unique(self.blend)
        self._windows = [(float(t), None if len(taus) == 1 else np.flatnonzero(self.blend == t)) for t in taus]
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

    @property
    def start_time(self) -> float:
        """When the first agent's blended reference starts to move [s, plan clock]: -max tau / 2."""
        return -float(self.blend.max()) / 2

    # ------------------------------------------------------------------ the plan's polyline
    # Internally times T are (K, N), each agent's own, or (K, 1), one time for every agent:
    # then the polyline's pieces are whole rows of the time-major arrays (one row gather per
    # time); the (K, N) form gathers per agent and time, with the same values.
    def _piece(self, T: np.ndarray):
        """Segment index (K, N) or (K, 1) and time into it (K, N|1, 1) clipped to [0, dt], for times
        T (K, N) or (K, 1)."""
        idx = np.clip(np.floor(T / self.dt).astype(np.int64), 0, self.horizon - 2)
        u = np.clip(T - idx * self.dt, 0.0, self.dt)
        return idx, u[..., None]

    def _at(self, a: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(K, N, 2): rows ``idx`` (K, N) of a time-major array (H or H-1, N, 2), each agent its
        own; for idx (K, 1), the whole rows."""
        return a[idx[:, 0]] if idx.shape[1] == 1 else a[idx, self._ar]

    def _per_window(self, t1: np.ndarray, f) -> np.ndarray:
        """(K, N, 2): ``f(T, tau)`` for T = t1 as a column (K, 1), for each distinct window tau,
        each agent's entries from its own window's evaluation."""
        T = t1[:, None]
        if len(self._windows) == 1:
            return f(T, self._windows[0][0])
        out = np.empty((len(t1), self.n_agents, 2))
        for tau, agents in self._windows:
            out[:, agents] = f(T, tau)[:, agents]
        return out

    def polyline(self, t) -> np.ndarray:
        """p_lin at times t: (N, 2) for a scalar t, (K, N, 2) for t of shape (K,)."""
        t1 = np.atleast_1d(np.asarray(t, dtype=float))
        return self._shape(self._polyline(self._grid(t1)), t)

    def _grid(self, t1: np.ndarray) -> np.ndarray:
        return t1[:, None]

    def _polyline(self, T: np.ndarray) -> np.ndarray:
        idx, u = self._piece(T)
        return self._at(self._w, idx) + u * self._at(self._vseg, idx)

    def _velocity_lin(self, T: np.ndarray) -> np.ndarray:
        idx, _ = self._piece(T)
        inside = ((T >= 0) & (T < self.duration))[..., None]
        return np.where(inside, self._at(self._vseg, idx), 0.0)

    def _antiderivative(self, T: np.ndarray) -> np.ndarray:
        """(K, N, 2) integral of p_lin from 0 to T (K, N) or (K, 1) (T may be < 0 or > duration)."""
        idx, u = self._piece(T)
        S = self._at(self._cum, idx) + u * (self._at(self._w, idx) + 0.5 * u * self._at(self._vseg, idx))
        S += self._w[0] * np.minimum(T, 0.0)[..., None]
        S += self._w[-1] * np.maximum(T - self.duration, 0.0)[..., None]
        return S

    def _position(self, t1: np.ndarray) -> np.ndarray:
        """(K, N, 2) blended reference position at times t1 (K,)."""
        return self._per_window(t1, lambda T, tau: (self._antiderivative(T + tau / 2)
                                                    - self._antiderivative(T - tau / 2)) / tau)

    # ------------------------------------------------------------------ the blended reference
    def reference(self, t):
        """(p, v, a) of the blended reference at t: each (N, 2), or (K, N, 2) for t (K,)."""
        t1 = np.atleast_1d(np.asarray(t, dtype=float))
        p = self._position(t1)
        v = self._per_window(t1, lambda T, tau: (self._polyline(T + tau / 2) - self._polyline(T - tau / 2)) / tau)
        a = self._per_window(t1, lambda T, tau: (self._velocity_lin(T + tau / 2)
                                                 - self._velocity_lin(T - tau / 2)) / tau)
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

    def schedule_grid(self, t0: float, steps: int):
        """:meth:`schedule` at the step grid t0 + k sim_dt, k = 0 .. steps-1, each (K, N, 2):
        one evaluation of the blended position on the grid extended by a step each way, the
        neighbours' values shared instead of evaluated three times."""
        return next(self.schedule_blocks(t0, steps, block=max(steps, 1)))[2:]

    def schedule_blocks(self, t0: float, steps: int, block: int = 128):
        """:meth:`schedule_grid` in blocks of ``block`` steps: yields (k0, k1, p, v, a), the rows
        k0 .. k1-1 of its arrays (the same values: every time comes from the one grid), so a
        caller can use each block while it is in cache instead of passing over whole-run arrays."""
        h = self.sim_dt
        if h is None:
            raise ValueError("schedule_grid: needs the tracker's sim_dt")
        t = t0 + h * np.arange(-1, steps + 1)
        for k0 in range(0, max(steps, 1), block):
            k1 = min(k0 + block, steps)
            P = self._position(t[k0:k1 + 2])
            p = P[1:-1]
            v = (p - P[:-2]) / h
            a = (P[2:] - 2 * p + P[:-2]) / h**2
            if not self.feedforward:
                v, a = np.zeros_like(v), np.zeros_like(a)
            yield k0, k1, p, v, a

    def feed(self, t) -> np.ndarray:
        """B(t) = m a_ff + kd v_ref, the state-independent part of :meth:`control`: (N, 2) or
        (K, N, 2). Lets a simulation loop precompute it for the whole run."""
        return self.feed_from(*self.schedule(t))

    def feed_from(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """B from a :meth:`schedule` result (p, v, a), each (..., N, 2)."""
        return self.mass * a + self.kd * v

    @property
    def correction_accel(self) -> np.ndarray:
        """(N, 1) a_c [m/s^2]: the braking the large-error correction plans with."""
        return CORRECTION_SHARE * self.fmax / self.mass

    @property
    def _brake2(self) -> np.ndarray:
        """(N, 1) 2 a_c, finite (an unlimited motor: a huge number, so that 0 * it is 0)."""
        return np.minimum(2.0 * self.correction_accel, 1e300)

    @property
    def pd_range(self) -> np.ndarray:
        """(N, 1) [m]: for per-axis errors |e| up to this the law is the linear PD
        (kp |e| <= kd sqrt(2 a_c |e|)); inf where kp = 0."""
        with np.errstate(divide="ignore", invalid="ignore"):
            r = self._brake2 * self.kd ** 2 / self.kp ** 2
        return np.where(self.kp > 0, r, np.inf)

    def correction(self, e: np.ndarray) -> np.ndarray:
        """law - PD for position errors e (..., N, 2): -sign(e) max(0, kp |e| - kd sqrt(2 a_c |e|)),
        zero within :attr:`pd_range`."""
        mag = np.abs(e)
        return -np.copysign(np.maximum(self.kp * mag - self.kd * np.sqrt(self._brake2 * mag), 0.0), e)

    def force(self, B: np.ndarray, p_ref: np.ndarray, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The control law (module docstring) from B = :meth:`feed`, clipped to +-fmax; all (..., N, 2)."""
        e = p_ref - p
        f = B + self.kp * e - self.kd * v + self.correction(e)
        return np.clip(f, -self.fmax, self.fmax)

    def control(self, t: float, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N, 2) forces [N] for positions p (N, 2) [m] and velocities v (N, 2) [m/s] at time t."""
        p_ref, v_ref, a = self.schedule(float(t))
        return self.force(self.feed_from(p_ref, v_ref, a), p_ref, p, v)

    @staticmethod
    def _shape(x: np.ndarray, t) -> np.ndarray:
        return x[0] if np.ndim(t) == 0 else x
