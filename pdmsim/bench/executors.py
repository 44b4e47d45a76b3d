"""Where the benchmark's tasks run: this process, a fork pool, or Ray (local or a cluster).

``executor_stream(tasks, run, workers, executor, ray_address)`` yields ``run(task)``
for every task in the order they finish; every worker is single-threaded and has the
planners (and, for a diffusion method, torch and the checkpoint) imported before its first
task, so no row's time includes an import.
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import socket
import sys
from collections.abc import Callable
from typing import Iterator

from pdmsim.errors import InputError

EXECUTORS = ("process", "ray")


def _preload(diffusion: bool = False) -> None:
    """Import the planners and the simulator once, so no plan's time includes an import; with
    ``diffusion`` the diffusion sampler too (torch), and its default checkpoint."""
    import importlib

    mods = ("planners.projection", "planners.classical.prioritized", "planners.classical.orca",
            "pdmsim.execute", "pdmsim.world") + (("planners.diffusion.sample",) if diffusion else ())
    for mod in mods:
        try:
            importlib.import_module(mod)
        except ImportError:  # reported per row as "unavailable"
            pass
    if diffusion:
        try:
            from planners.diffusion.sample import load_model

            load_model(None)  # cached per process: the first plan does not pay for it
        except Exception:  # no checkpoint: each diffusion row reports "unavailable" itself
            pass


def _uses_diffusion(tasks: list[tuple]) -> bool:
    """Whether any task's method samples the diffusion model."""
    from planners.registry import DIFFUSION_METHODS

    return any(t[2] in DIFFUSION_METHODS for t in tasks)


def _worker_init(diffusion: bool = False) -> None:
    # One thread per worker: the workers are the parallelism, and timings stay comparable.
    # A forked worker inherits numpy's OpenBLAS as loaded (one thread: pdmsim.threads); the
    # variables reach the libraries a worker loads itself.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _preload(diffusion)


def _ray_task(run: Callable[[tuple], dict], task: tuple) -> dict:
    """``run(task)`` in a Ray worker (single-threaded by the runtime env; imports done first)."""
    _preload(_uses_diffusion([task]))
    return run(task)


def _reachable(address: str, timeout_s: float = 5.0) -> None:
    """InputError unless a HOST:PORT address accepts a connection (Ray's own connect retries
    a dead address for minutes). Other forms ('auto', 'ray://...') are left to Ray."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or "/" in host:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise InputError(f"--ray-address: no Ray cluster answers at {address} ({e.strerror or e})") from None


@contextlib.contextmanager
def executor_stream(tasks: list[tuple], run: Callable[[tuple], dict], workers: int, executor: str,
                    ray_address: str | None = None) -> Iterator[Iterator[dict]]:
    """Yield an iterator of ``run(task)`` results in the order they finish (``run``: a
    module-level function, so that a worker process can import it).

    ``process``: this process (workers = 1) or a fork pool of ``workers`` processes;
    ``ray``: a local Ray instance with ``workers`` CPUs (started here unless one is running,
    and shut down again), or, with ``ray_address``, the running Ray cluster there (every
    CPU it has; this process connects as a client and disconnects at the end). On an
    exception (Ctrl-C) the outstanding work is cancelled.
    """
    if executor == "ray":
        try:
            import ray
        except ImportError:
            raise InputError("--executor ray: the ray package is not installed "
                             "(pip install 'pdmsim[ray]')") from None
        started = not ray.is_initialized()
        if started:
            threads = {v: "1" for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
            if ray_address:
                _reachable(ray_address)
            where = (dict(address=ray_address) if ray_address else
                     dict(num_cpus=workers, include_dashboard=False))
            try:
                ray.init(**where, log_to_driver=False, runtime_env={"env_vars": threads})
            except ConnectionError as e:
                raise InputError(f"--ray-address: no Ray cluster at {ray_address!r} ({e})") from None
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        pending = [remote.remote(run, t) for t in tasks]

        def finished():
            nonlocal pending
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        try:
            yield finished()
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()
        return
    if workers == 1 or len(tasks) <= 1:
        _preload(_uses_diffusion(tasks))
        yield map(run, tasks)
        return
    pool = mp.get_context("fork").Pool(min(workers, len(tasks)), initializer=_worker_init,
                                       initargs=(_uses_diffusion(tasks),))
    try:
        yield pool.imap_unordered(run, tasks, chunksize=1)
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
