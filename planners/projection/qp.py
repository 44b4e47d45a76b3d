"""Guarded ProxQP: ``min 1/2 z'Hz + g'z  s.t.  l <= C z <= u``, with Clarabel as the second solver.

Which solver answers is decided by the solvers' own results, never by the clock: ProxQP gets
an iteration budget (``max_iter`` outer, ``MAX_ITER_IN`` inner iterations); a solve that it
does not report solved within it (its iteration limit reached, a reported infeasibility, an
error) is re-solved by Clarabel through qpsolvers, which has its own iteration budget.

Wall time is only the hard stop of the whole projection (``deadline``): ProxQP 0.8's sparse
backend (sparse Cholesky) can hang inside a single iteration on some QPs, ignoring every
iteration limit (``max_iter`` 10 and ``max_iter_in`` 10 did not stop it on a QP of 496
variables and 458 rows that the dense backend solves in 35 iterations), and such a call
cannot be interrupted from Python. So by default (``guard``) every ProxQP solve runs in one
persistent worker *process* (a plain subprocess speaking pickles over pipes, safe beside
torch threads), and the caller waits for it until the deadline only. When the deadline
passes first the worker is killed and the result is ``timeout``: no solver is switched, the
projection ends there and its certificate says ``timed_out``. Clarabel gets the time left
to the deadline as its own time limit, reported the same way.

The worker keeps one ProxQP object per sparsity pattern (``key``): a repeated pattern is
``update``-d in place and warm-started from its previous result instead of being set up
again (``warm``, the default: far fewer ProxQP iterations). The backend is chosen by the QP's
size alone: at most ``DENSE_MAX_VARS`` variables the dense one, above it the sparse one
(``QPSolver(dense_max_vars=...)`` moves the limit for one solver). The limit stays small: at
the hundreds to thousands of variables of alm's and scp's QPs the dense backend does not
hang, but each solve takes an order of magnitude longer than Clarabel's (docs/projection.md).
"""
from __future__ import annotations

import atexit
import math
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
DENSE_MAX_VARS = 120  # ProxQP's dense backend up to this many variables, sparse above
CACHE_SIZE = 8
MAX_ITER = 4000  # ProxQP's outer iterations per solve (its budget)
MAX_ITER_IN = 1500  # ProxQP's inner iterations per outer one
FALLBACK_MAX_ITER = 200  # Clarabel's interior-point iterations per solve (its default)


@dataclass
class QPResult:
    """x (n,), z (m,) row duals, status in {'solved', 'inaccurate', 'infeasible', 'failed',
    'timeout'}, iterations, wall time [s], solver name. 'inaccurate': ProxQP's iteration
    budget ran out; 'timeout': the hard stop (the deadline) came first."""

    x: np.ndarray | None
    z: np.ndarray | None
    status: str
    iters: int
    time_s: float
    solver: str

    @property
    def ok(self) -> bool:
        """Solved, with a finite solution (what the projection may use)."""
        return self.status == "solved" and self.x is not None and bool(np.all(np.isfinite(self.x)))


# ------------------------------------------------------------------ ProxQP core


def _settings(qp, eps: float, max_iter: int, warm: bool) -> None:
    from proxsuite import proxqp

    s = qp.settings
    s.eps_abs, s.eps_rel = eps, 0.0
    s.max_iter, s.max_iter_in = max_iter, MAX_ITER_IN
    s.verbose = False
    s.initial_guess = (proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT if warm
                       else proxqp.InitialGuess.NO_INITIAL_GUESS)


def _proxqp_solve(cache: OrderedDict, key, H, g, C, l, u, eps: float, max_iter: int, warm: bool,
                  dense_max_vars: int | None = None):
    """Solve with a cached ProxQP object for ``key`` (None: no reuse), the dense backend at
    most ``dense_max_vars`` variables (None: ``DENSE_MAX_VARS``). Returns a tuple."""
    from proxsuite import proxqp

    t0 = time.perf_counter()
    n, m = len(g), len(l)
    l, u = np.clip(l, -BIG, BIG), np.clip(u, -BIG, BIG)
    dense = n <= (DENSE_MAX_VARS if dense_max_vars is None else dense_max_vars)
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
    _send(out, "ready")  # imports done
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
    it, so that after a hard stop (the worker killed) the next projection finds one ready.
    """

    proc = None
    spare = None
    ready = False  # proc's "ready" has been read

    @staticmethod
    def _spawn():
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
                   OMP_NUM_THREADS="1")
        cmd = [sys.executable, "-c", "from planners.projection.qp import worker_main; worker_main()"]
        # its own session: a Ctrl-C at the terminal (sent to the whole foreground process
        # group) is the caller's to handle; the worker would die of it with a traceback
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, cwd=root,
                                start_new_session=True)

    @staticmethod
    def _wait(proc, deadline: float) -> bool:
        """Whether ``proc`` has something to read before ``deadline`` (inf: wait as long as it takes)."""
        wait = None if math.isinf(deadline) else max(0.0, deadline - time.perf_counter())
        return bool(select.select([proc.stdout], [], [], wait)[0])

    @classmethod
    def ensure(cls, deadline: float = math.inf):
        """The worker, ready; None when it could not start (it died: the caller asks the
        second solver); "timeout" when ``deadline`` passed during its imports (it is kept, and
        the next call finds it further on)."""
        if cls.proc is None or cls.proc.poll() is not None:
            standby = cls.spare is not None and cls.spare.poll() is None
            cls.proc, cls.spare, cls.ready = (cls.spare if standby else cls._spawn()), None, False
        if not cls.ready:
            if not cls._wait(cls.proc, deadline):
                return "timeout"
            try:
                cls.ready = _recv(cls.proc.stdout) == "ready"
            except (OSError, EOFError, pickle.PickleError):
                cls.ready = False
            if not cls.ready:
                cls.kill()
                return None
        if cls.spare is None:
            cls.spare = cls._spawn()
        return cls.proc

    @classmethod
    def call(cls, msg, deadline: float):
        """The worker's reply; "timeout" when ``deadline`` (a ``time.perf_counter()`` value, the
        hard stop) passes first (the worker is then killed); None when no worker answers (it
        did not start or it died: the caller asks the second solver)."""
        proc = cls.ensure(deadline)
        if proc is None or proc == "timeout":
            return proc
        try:
            _send(proc.stdin, msg)
            if cls._wait(proc, deadline):
                return _recv(proc.stdout)
            cls.kill()
            return "timeout"
        except (OSError, EOFError, pickle.PickleError):
            pass
        cls.kill()
        return None

    @classmethod
    def kill(cls):
        if cls.proc is not None:
            cls.proc.kill()
            cls.proc.wait(5)
        cls.proc, cls.ready = None, False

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
        cls.ready = False


atexit.register(_Worker.stop)


# ------------------------------------------------------------------- fallback


def solve_qpsolvers(H, g, C, l, u, solver: str = "clarabel", deadline: float = math.inf,
                    max_iter: int = FALLBACK_MAX_ITER) -> QPResult:
    """The same QP through qpsolvers (rows split into one-sided G z <= h), within ``max_iter``
    iterations; ``deadline`` (a ``time.perf_counter()`` value) is its hard stop, reported as
    'timeout'."""
    import qpsolvers

    t0 = time.perf_counter()
    time_limit = max(0.0, deadline - t0)
    C = sp.csr_matrix(C)
    fu, fl = np.isfinite(u) & (u < BIG), np.isfinite(l) & (l > -BIG)
    G = sp.vstack([C[fu], -C[fl]]).tocsc()
    h = np.concatenate([u[fu], -l[fl]])
    opts = {"max_iter": max_iter}
    if solver != "clarabel":  # another qpsolvers solver (osqp-like settings)
        opts.update(eps_abs=1e-9, eps_rel=1e-9, polishing=True)
    if math.isfinite(time_limit):
        opts["time_limit"] = time_limit
    try:
        prob = qpsolvers.Problem(sp.csc_matrix(H), g, G, h)
        sol = qpsolvers.solve_problem(prob, solver=solver, **opts)
    except Exception as e:  # noqa: BLE001 - a failed fallback is a failed step, not a crash
        return QPResult(None, None, "failed", 0, time.perf_counter() - t0, f"{solver}: {e!r}")
    ok = sol.found and sol.x is not None
    if not ok and "MaxTime" in str(sol.extras.get("status", "")):
        return QPResult(None, None, "timeout", 0, time.perf_counter() - t0, solver)
    z = None
    if ok and sol.z is not None:
        z = np.zeros(len(l))
        z[np.flatnonzero(fu)] += sol.z[: fu.sum()]
        z[np.flatnonzero(fl)] -= sol.z[fu.sum():]
    return QPResult(sol.x if ok else None, z, "solved" if ok else "failed", 0, time.perf_counter() - t0, solver)


# -------------------------------------------------------------------- facade


class QPSolver:
    """ProxQP (in the guard process unless ``guard`` is False), one persistent object per
    pattern, and Clarabel where ProxQP does not report the QP solved within ``max_iter``.

    ``eps`` is ProxQP's absolute tolerance. ``proxqp`` False sends every solve to the second
    solver (``fallback``, a qpsolvers name). ``timed_out`` turns True once a solve met its
    deadline (the caller's hard stop). ``dense_max_vars``: ProxQP's dense backend for QPs of at
    most this many variables, the sparse one above (None: ``DENSE_MAX_VARS`` at each solve).
    """

    def __init__(self, guard: bool = True, eps: float = 1e-9, max_iter: int = MAX_ITER,
                 fallback: str = "clarabel", warm: bool = True, proxqp: bool = True,
                 fallback_max_iter: int = FALLBACK_MAX_ITER, dense_max_vars: int | None = None):
        self.dense_max_vars = dense_max_vars  # None: the module's DENSE_MAX_VARS at each solve
        self.guard, self.eps, self.max_iter, self.proxqp = guard, eps, max_iter, proxqp
        self.fallback, self.fallback_max_iter, self.warm = fallback, fallback_max_iter, warm
        self._cache: OrderedDict = OrderedDict()
        self.n_solves = self.n_fallbacks = 0
        self.timed_out = False

    def solve(self, H, g, C, l, u, key=None, deadline: float = math.inf) -> QPResult:
        """H (n, n) csc, g (n,), C (m, n) csc, l, u (m,); ``key`` names the sparsity pattern;
        ``deadline``: a ``time.perf_counter()`` value, the hard stop (with ``guard`` False a
        ProxQP call cannot be stopped, so it is checked only between solves)."""
        self.n_solves += 1
        if time.perf_counter() >= deadline:
            return self._stop(QPResult(None, None, "timeout", 0, 0.0, "proxqp" if self.proxqp else self.fallback))
        H, C = sp.csc_matrix(H), sp.csc_matrix(C)
        g, l, u = np.asarray(g, float), np.asarray(l, float), np.asarray(u, float)
        if not self.proxqp:
            self.n_fallbacks += 1
            return self._stop(solve_qpsolvers(H, g, C, l, u, self.fallback, deadline, self.fallback_max_iter))
        dmax = DENSE_MAX_VARS if self.dense_max_vars is None else self.dense_max_vars
        args = (key, H, g, C, l, u, self.eps, self.max_iter, self.warm, dmax)
        t0 = time.perf_counter()
        reply = _proxqp_solve(self._cache, *args) if not self.guard else _Worker.call(args, deadline)
        if reply == "timeout":
            return self._stop(QPResult(None, None, "timeout", 0, time.perf_counter() - t0, "proxqp"))
        if reply is None:  # no worker answered: Clarabel instead
            res = QPResult(None, None, "failed", 0, time.perf_counter() - t0, "proxqp: no worker")
        else:
            res = QPResult(*reply)
        if res.ok:
            return res
        # ProxQP did not solve it within its budget (or called a QP infeasible: every QP built
        # here is feasible, the current iterate satisfies its rows): the second solver
        self.n_fallbacks += 1
        fb = solve_qpsolvers(H, g, C, l, u, self.fallback, deadline, self.fallback_max_iter)
        fb.time_s += res.time_s
        return self._stop(fb)

    def _stop(self, res: QPResult) -> QPResult:
        if res.status == "timeout":
            self.timed_out = True
        return res
