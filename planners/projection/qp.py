"""Guarded ProxQP: ``min 1/2 z'Hz + g'z  s.t.  l <= C z <= u``, with a watchdog and a fallback.

ProxQP 0.8's sparse solver has been seen to hang (ignoring ``max_iter``, not interruptible
from Python). So by default every solve runs in one persistent worker *process* (a plain
subprocess speaking pickles over pipes, safe beside torch threads); the caller waits at most
``time_budget`` seconds, then kills the worker and re-solves in-process with a second solver through qpsolvers
(Clarabel, which honours a time limit). The worker keeps one ProxQP object per sparsity
pattern (``key``): a repeated pattern is ``update``-d in place and warm-started from its
previous result instead of being set up again (``warm``, the default: far fewer ProxQP
iterations; ``solve(x0, None, None)``, another mode, can hang). Tiny problems use the dense
backend, the rest the sparse one (the dense one is far slower at hundreds of variables).
"""
from __future__ import annotations

import atexit
import os
import pickle
import select
import struct
import subprocess
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

BIG = 1e20  # ProxQP's "no bound"
DENSE_MAX_VARS = 120
CACHE_SIZE = 8
STARTUP_TIMEOUT = 120.0  # seconds for the worker's imports (not counted in any solve's budget)
MAX_TIMEOUTS = 3  # after this many hung solves a solver sends everything to its fallback
HANG_FLOOR = 0.25  # seconds: no solve with a known typical time is judged hung sooner


@dataclass
class QPResult:
    """x (n,), z (m,) row duals, status in {'solved', 'inaccurate', 'infeasible', 'failed',
    'timeout'}, iterations, wall time [s], solver name."""

    x: np.ndarray | None
    z: np.ndarray | None
    status: str
    iters: int
    time_s: float
    solver: str

    @property
    def ok(self) -> bool:
        return self.status in ("solved", "inaccurate") and self.x is not None and np.all(np.isfinite(self.x))


# ------------------------------------------------------------------ ProxQP core


def _settings(qp, eps: float, max_iter: int, warm: bool) -> None:
    from proxsuite import proxqp

    s = qp.settings
    s.eps_abs, s.eps_rel = eps, 0.0
    s.max_iter, s.max_iter_in = max_iter, 1500
    s.verbose = False
    s.initial_guess = (proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT if warm
                       else proxqp.InitialGuess.NO_INITIAL_GUESS)


def _proxqp_solve(cache: OrderedDict, key, H, g, C, l, u, eps: float, max_iter: int, warm: bool):
    """Solve with a cached ProxQP object for ``key`` (None: no reuse). Returns a tuple."""
    from proxsuite import proxqp

    t0 = time.perf_counter()
    n, m = len(g), len(l)
    l, u = np.clip(l, -BIG, BIG), np.clip(u, -BIG, BIG)
    dense = n <= DENSE_MAX_VARS
    qp = cache.get(key) if key is not None else None
    if qp is not None:
        cache.move_to_end(key)
        _settings(qp, eps, max_iter, warm)
        if dense:
            qp.update(H=H.toarray(), g=g, C=C.toarray(), l=l, u=u)
        else:
            qp.update(H=H, g=g, C=C, l=l, u=u)
    else:
        qp = proxqp.dense.QP(n, 0, m) if dense else proxqp.sparse.QP(n, 0, m)
        _settings(qp, eps, max_iter, False)
        if dense:
            qp.init(H.toarray(), g, None, None, C.toarray(), l, u)
        else:
            qp.init(H, g, None, None, C, l, u)
        if key is not None:
            cache[key] = qp
            while len(cache) > CACHE_SIZE:
                cache.popitem(last=False)
    qp.solve()
    st = qp.results.info.status
    S = proxqp.QPSolverOutput
    status = {S.PROXQP_SOLVED: "solved", S.PROXQP_MAX_ITER_REACHED: "inaccurate",
              S.PROXQP_PRIMAL_INFEASIBLE: "infeasible"}.get(st, "failed")
    return (np.array(qp.results.x), np.array(qp.results.z), status,
            int(qp.results.info.iter), time.perf_counter() - t0, "proxqp-" + ("dense" if dense else "sparse"))


def _send(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _read_exact(stream, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = stream.read(n - len(buf))
        if not chunk:
            raise EOFError("QP worker closed its pipe")
        buf += chunk
    return buf


def _recv(stream):
    (n,) = struct.unpack("<Q", _read_exact(stream, 8))
    return pickle.loads(_read_exact(stream, n))


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this worker when its parent dies (a hung solve holds the GIL, so
    no Python-level check could run)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # pragma: no cover - not Linux
        pass


def worker_main() -> None:  # pragma: no cover - runs in the child process
    """Serve solves over stdin/stdout (started with ``python -c``: ``-m`` would run this module
    a second time beside the copy the package imports, and runpy warns about that)."""
    _die_with_parent()
    cache: OrderedDict = OrderedDict()
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing but replies may reach the pipe
    _send(out, "ready")  # imports done: from here on only solves count against a budget
    while True:
        try:
            msg = _recv(inp)
        except EOFError:
            return
        if msg is None:
            return
        try:
            reply = _proxqp_solve(cache, *msg)
        except Exception as e:  # report, never die silently
            reply = (None, None, "failed", 0, 0.0, f"proxqp error: {e!r}")
        _send(out, reply)


class _Worker:
    """The one guard process shared by all solvers of this Python process, and a standby.

    A plain subprocess (not multiprocessing), so it neither re-imports the caller's main
    module nor inherits torch's threads. A standby worker imports in the background beside
    it: a fresh worker's imports take about 0.5 s, as long as a hang's budget itself, and
    ProxQP's hangs come in runs (three in a row on one N = 8 projection), so a kill swaps the
    standby in at once.
    """

    proc = None
    spare = None

    @staticmethod
    def _spawn():
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
                   OMP_NUM_THREADS="1")
        cmd = [sys.executable, "-c", "from planners.projection.qp import worker_main; worker_main()"]
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, cwd=root)

    @staticmethod
    def _ready(proc) -> bool:
        """Wait for ``proc``'s imports (outside any solve's budget: seconds on a loaded machine)."""
        ready, _, _ = select.select([proc.stdout], [], [], STARTUP_TIMEOUT)
        try:
            return bool(ready) and _recv(proc.stdout) == "ready"
        except (OSError, EOFError, pickle.PickleError):
            return False

    @classmethod
    def ensure(cls):
        if cls.proc is None or cls.proc.poll() is not None:
            standby = cls.spare is not None and cls.spare.poll() is None
            cls.proc, cls.spare = (cls.spare if standby else cls._spawn()), None
            if not cls._ready(cls.proc):
                cls.kill()  # no worker: the caller falls back
                return None
        if cls.spare is None:
            cls.spare = cls._spawn()
        return cls.proc

    @classmethod
    def call(cls, msg, timeout: float):
        """The worker's reply, or None after ``timeout`` seconds (the worker is then killed)."""
        proc = cls.ensure()
        if proc is None:
            return None
        try:
            _send(proc.stdin, msg)
            ready, _, _ = select.select([proc.stdout], [], [], timeout)
            if ready:
                return _recv(proc.stdout)
        except (OSError, EOFError, pickle.PickleError):
            pass
        cls.kill()
        return None

    @classmethod
    def kill(cls):
        if cls.proc is not None:
            cls.proc.kill()
            cls.proc.wait(5)
        cls.proc = None

    @classmethod
    def stop(cls):
        for proc in (cls.proc, cls.spare):
            if proc is not None and proc.poll() is None:
                try:
                    _send(proc.stdin, None)
                    proc.wait(2)
                except Exception:
                    pass
                if proc.poll() is None:
                    proc.kill()
        cls.proc = cls.spare = None


atexit.register(_Worker.stop)


# ------------------------------------------------------------------- fallback


def solve_qpsolvers(H, g, C, l, u, solver: str = "clarabel", time_limit: float = 10.0) -> QPResult:
    """The same QP through qpsolvers (rows split into one-sided G z <= h)."""
    import qpsolvers

    t0 = time.perf_counter()
    C = sp.csr_matrix(C)
    fu, fl = np.isfinite(u) & (u < BIG), np.isfinite(l) & (l > -BIG)
    G = sp.vstack([C[fu], -C[fl]]).tocsc()
    h = np.concatenate([u[fu], -l[fl]])
    opts = {"time_limit": time_limit} if solver == "clarabel" else {"time_limit": time_limit, "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000, "polishing": True}
    try:
        prob = qpsolvers.Problem(sp.csc_matrix(H), g, G, h)
        sol = qpsolvers.solve_problem(prob, solver=solver, **opts)
    except Exception as e:  # noqa: BLE001 - a failed fallback is a failed step, not a crash
        return QPResult(None, None, "failed", 0, time.perf_counter() - t0, f"{solver}: {e!r}")
    ok = sol.found and sol.x is not None
    z = None
    if ok and sol.z is not None:
        z = np.zeros(len(l))
        z[np.flatnonzero(fu)] += sol.z[: fu.sum()]
        z[np.flatnonzero(fl)] -= sol.z[fu.sum():]
    return QPResult(sol.x if ok else None, z, "solved" if ok else "failed", 0, time.perf_counter() - t0, solver)


# -------------------------------------------------------------------- facade


class QPSolver:
    """ProxQP with a watchdog (``guard``), one persistent object per pattern, and a fallback.

    ``time_budget`` [s] bounds one solve in the worker (less once typical solve times are
    known, see ``budget``); past it the worker is killed and the problem goes to
    ``fallback`` (a qpsolvers name, given ``fallback_time`` seconds). ``eps`` is ProxQP's
    absolute tolerance. After ``max_timeouts`` hung solves every later one goes straight to
    the fallback.
    """

    def __init__(self, guard: bool = True, time_budget: float = 10.0, eps: float = 1e-9,
                 max_iter: int = 4000, fallback: str = "clarabel", warm: bool = True,
                 fallback_time: float = 10.0, max_timeouts: int = MAX_TIMEOUTS):
        self.guard, self.time_budget, self.eps, self.max_iter = guard, time_budget, eps, max_iter
        self.max_timeouts = max_timeouts
        self.fallback_time = fallback_time
        self.fallback, self.warm = fallback, warm
        self._cache: OrderedDict = OrderedDict()
        self._times: list = []
        self._nnz = 0
        self.n_solves = self.n_timeouts = self.n_fallbacks = 0

    def budget(self) -> float:
        """Seconds this solve may take: ``time_budget``, or far less once typical times are known.

        A hung ProxQP never returns, so waiting the full budget each time is costly; a solve
        that takes 30x the median of this solver's recent solves (and over HANG_FLOOR) is treated
        as hung.
        """
        if len(self._times) < 5:
            return min(self.time_budget, 0.5 + 2e-5 * self._nnz)
        return min(self.time_budget, max(HANG_FLOOR, 30.0 * float(np.median(self._times[-50:]))))

    def solve(self, H, g, C, l, u, key=None) -> QPResult:
        """H (n, n) csc, g (n,), C (m, n) csc, l, u (m,); ``key`` names the sparsity pattern."""
        self.n_solves += 1
        H, C = sp.csc_matrix(H), sp.csc_matrix(C)
        self._nnz = H.nnz + C.nnz
        if self.n_timeouts >= self.max_timeouts:  # ProxQP keeps hanging on this problem: stop asking
            self.n_fallbacks += 1
            return solve_qpsolvers(H, g, C, l, u, self.fallback, self.fallback_time)
        args = (key, H, np.asarray(g, float), C, np.asarray(l, float), np.asarray(u, float),
                self.eps, self.max_iter, self.warm)
        if not self.guard:
            res = QPResult(*_proxqp_solve(self._cache, *args))
        else:
            t0 = time.perf_counter()
            reply = _Worker.call(args, self.budget())
            if reply is not None:
                res = QPResult(*reply)
            else:
                self.n_timeouts += 1
                res = QPResult(None, None, "timeout", 0, time.perf_counter() - t0, "proxqp")
        if res.ok:
            self._times.append(res.time_s)
            return res
        # every QP built here is feasible (the current iterate satisfies its rows), so a
        # reported infeasibility is ProxQP's mistake: ask the second solver
        self.n_fallbacks += 1
        fb = solve_qpsolvers(H, args[2], C, args[4], args[5], self.fallback, self.fallback_time)
        fb.time_s += res.time_s
        return fb

