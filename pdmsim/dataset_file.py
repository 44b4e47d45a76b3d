"""The ``pdmsim.dataset/1`` file: ``Instance`` records, writing the arrays, reading them back.

The arrays and their padding are listed in ``pdmsim.dataset``'s docstring; a build writes
them through ``pdmsim.dataset.write_npz`` (atomically), training reads them with
``load_dataset``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .scenario import Scenario

FORMAT = "pdmsim.dataset/1"


@dataclass
class Instance:
    """One kept instance: its scenario, the plan ``trajectories`` (N, H, 2) [m], and provenance.

    ``length_before`` / ``length_after`` [m]: total path length of the planner's plan and of
    ``trajectories``; ``smoothed``: ``trajectories`` is the smoothed plan.
    """

    scenario: Scenario
    trajectories: np.ndarray
    index: int
    seed: int
    stats: dict
    spec: str = ""
    length_before: float = float("nan")
    length_after: float = float("nan")
    smoothed: bool = False


def save_npz(path, arr: dict) -> None:
    # A file object, not a name: np.savez would append ".npz" to a name without it.
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arr)


def npz_arrays(specs, base_seed: int, kept: list[dict], smooth_passes: int) -> dict:
    """The npz's arrays (the table in ``pdmsim.dataset``'s docstring); ``specs``: the build's
    ``Spec`` list."""
    K = len(kept)
    scns = [r["scenario"] for r in kept]
    nmax = max((s.n_agents for s in scns), default=0)
    mmax = max((s.n_obstacles for s in scns), default=0)
    hmax = max((s.horizon for s in scns), default=0)
    f = lambda *shape: np.full(shape, np.nan)  # noqa: E731 - padded float arrays
    arr = {
        "trajectories": f(K, nmax, hmax, 2), "starts": f(K, nmax, 2), "goals": f(K, nmax, 2),
        "radii": f(K, nmax), "vmax": f(K, nmax), "amax": f(K, nmax), "obstacle_centers": f(K, mmax, 2),
        "obstacle_radii": f(K, mmax), "workspace": f(K, 2, 2), "dt": f(K),
    }
    for k, (r, s) in enumerate(zip(kept, scns)):
        n, m, h = s.n_agents, s.n_obstacles, s.horizon
        arr["trajectories"][k, :n, :h] = r["trajectories"]
        arr["starts"][k, :n] = s.starts
        arr["goals"][k, :n] = s.goals
        arr["radii"][k, :n] = s.radii
        arr["vmax"][k, :n] = s.vmax
        arr["amax"][k, :n] = s.amax  # inf: no acceleration limit
        arr["obstacle_centers"][k, :m] = s.obstacle_centers
        arr["obstacle_radii"][k, :m] = s.obstacle_radii
        arr["workspace"][k] = s.workspace
        arr["dt"][k] = s.dt
    ints = lambda vals: np.array(vals, dtype=np.int64).reshape(K)  # noqa: E731
    floats = lambda vals: np.array(vals, dtype=float).reshape(K)  # noqa: E731
    strs = lambda vals: np.array(vals, dtype=str).reshape(K)  # noqa: E731
    lengths = [float(np.linalg.norm(np.diff(r["trajectories"], axis=1), axis=-1).sum()) for r in kept]
    families = sorted({s.family for s in specs})
    arr.update(
        format=np.array(FORMAT), family=np.array(families[0] if len(families) == 1 else "mixed"),
        base_seed=np.array(int(base_seed)),
        index=ints([r["index"] for r in kept]), seed=ints([r["seed"] for r in kept]),
        families=strs([s.family for s in scns]),
        specs=strs([r.get("spec", s.family) for r, s in zip(kept, scns)]),
        n_agents=ints([s.n_agents for s in scns]), n_obstacles=ints([s.n_obstacles for s in scns]),
        horizon=ints([s.horizon for s in scns]),
        time_s=floats([r["stats"].get("time_s", np.nan) for r in kept]),
        restarts=ints([r["stats"].get("restarts", 0) for r in kept]),
        expanded=ints([r["stats"].get("expanded", 0) for r in kept]),
        stats_json=strs([json.dumps(r["stats"]) for r in kept]),
        names=strs([s.name for s in scns]),
        length_before=floats([r.get("length_before", L) for r, L in zip(kept, lengths)]),
        length_after=floats(lengths),
        smoothed=np.array([bool(r.get("smoothed", False)) for r in kept], dtype=bool).reshape(K),
        smooth_passes=np.array(int(smooth_passes)),
    )
    return arr


def load_dataset(path: str | Path) -> list[Instance]:
    """Read a ``pdmsim.dataset/1`` file back into ``Instance`` objects (padding removed)."""
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, ValueError):
        raise InputError(f"{path}: not a readable npz file") from None
    with z:
        if "format" not in z.files or str(z["format"]) != FORMAT:
            raise InputError(f"{path}: format: expected {FORMAT!r}")
        d = {k: z[k] for k in z.files}
    K = len(d["index"])
    families = d.get("families", np.full(K, str(d["family"])))
    out = []
    for k in range(K):
        n, m, h = int(d["n_agents"][k]), int(d["n_obstacles"][k]), int(d["horizon"][k])
        scn = Scenario(
            name=str(d["names"][k]), family=str(families[k]), workspace=d["workspace"][k].copy(),
            horizon=h, dt=float(d["dt"][k]), starts=d["starts"][k, :n].copy(),
            goals=d["goals"][k, :n].copy(), radii=d["radii"][k, :n].copy(),
            vmax=d["vmax"][k, :n].copy(),
            amax=d["amax"][k, :n].copy() if "amax" in d else None,
            obstacle_centers=d["obstacle_centers"][k, :m].reshape(m, 2).copy(),
            obstacle_radii=d["obstacle_radii"][k, :m].copy())
        X = d["trajectories"][k, :n, :h].copy()
        length = float(np.linalg.norm(np.diff(X, axis=1), axis=-1).sum())
        out.append(Instance(
            scn, X, int(d["index"][k]), int(d["seed"][k]), json.loads(str(d["stats_json"][k])),
            spec=str(d["specs"][k]) if "specs" in d else scn.family,
            length_before=float(d["length_before"][k]) if "length_before" in d else length,
            length_after=float(d["length_after"][k]) if "length_after" in d else length,
            smoothed=bool(d["smoothed"][k]) if "smoothed" in d else False))
    return out
