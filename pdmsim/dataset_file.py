"""The dataset file: ``Instance`` records, writing the arrays, reading them back.

The arrays and their padding are listed in ``pdmsim.dataset``'s docstring; a build writes
them through ``pdmsim.dataset.write_npz`` (atomically), training reads them with
``load_dataset``. A file whose instances are static cylinders only is ``pdmsim.dataset/1``
(its keys as before boxes and moving cylinders existed); a file with a box or a moving
cylinder in any instance is ``pdmsim.dataset/2``, which adds the ``WORLD_KEYS`` (so a reader
that knows only ``/1`` refuses it instead of dropping its obstacles). ``load_dataset`` reads
both.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .scenario import Scenario

FORMAT = "pdmsim.dataset/1"
FORMAT_WORLDS = "pdmsim.dataset/2"  # FORMAT plus WORLD_KEYS: boxes and moving cylinders
FORMATS = (FORMAT, FORMAT_WORLDS)
WORLD_KEYS = ("n_boxes", "boxes", "n_movers", "mover_radii", "mover_points", "mover_paths",
              "obstacle_ids")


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
    if any(s.n_boxes or s.n_movers for s in scns):
        arr.update(world_arrays(scns))
        arr["format"] = np.array(FORMAT_WORLDS)
    return arr


def world_arrays(scns) -> dict:
    """The ``WORLD_KEYS`` arrays of scenarios ``scns`` (the table in ``pdmsim.dataset``)."""
    K = len(scns)
    bmax = max((s.n_boxes for s in scns), default=0)
    vmax = max((s.n_movers for s in scns), default=0)
    pmax = max((len(p) for s in scns for p in s.mover_paths), default=0)
    amax = max((s.n_all_obstacles for s in scns), default=0)
    arr = {"n_boxes": np.array([s.n_boxes for s in scns], dtype=np.int64).reshape(K),
           "boxes": np.full((K, bmax, 5), np.nan),
           "n_movers": np.array([s.n_movers for s in scns], dtype=np.int64).reshape(K),
           "mover_radii": np.full((K, vmax), np.nan), "mover_points": np.zeros((K, vmax), np.int64),
           "mover_paths": np.full((K, vmax, pmax, 3), np.nan),
           "obstacle_ids": np.zeros((K, amax), np.int64)}
    for k, s in enumerate(scns):
        arr["boxes"][k, :s.n_boxes] = s.boxes
        arr["mover_radii"][k, :s.n_movers] = s.mover_radii
        for j, p in enumerate(s.mover_paths):
            arr["mover_points"][k, j] = len(p)
            arr["mover_paths"][k, j, :len(p)] = p
        arr["obstacle_ids"][k, :s.n_all_obstacles] = s.obstacle_ids
    return arr


def load_dataset(path: str | Path) -> list[Instance]:
    """Read a ``pdmsim.dataset/1`` or ``/2`` file back into ``Instance`` objects (padding
    removed). A field that cannot be read raises ``InputError`` naming the file, the
    instance and the field."""
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, ValueError):
        raise InputError(f"{path}: not a readable npz file") from None
    with z:
        if "format" not in z.files or str(z["format"]) not in FORMATS:
            raise InputError(f"{path}: format: expected {FORMAT!r} or {FORMAT_WORLDS!r}")
        d = {k: z[k] for k in z.files}
    worlds = str(d["format"]) == FORMAT_WORLDS
    if worlds:
        missing = [k for k in WORLD_KEYS if k not in d]
        if missing:
            raise InputError(f"{path}: {missing[0]}: missing (a {FORMAT_WORLDS} file holds {', '.join(WORLD_KEYS)})")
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
            obstacle_radii=d["obstacle_radii"][k, :m].copy(),
            **(_world_fields(d, k, m, f"{path}: instance {int(d['index'][k])}") if worlds else {}))
        X = d["trajectories"][k, :n, :h].copy()
        length = float(np.linalg.norm(np.diff(X, axis=1), axis=-1).sum())
        out.append(Instance(
            scn, X, int(d["index"][k]), int(d["seed"][k]), json.loads(str(d["stats_json"][k])),
            spec=str(d["specs"][k]) if "specs" in d else scn.family,
            length_before=float(d["length_before"][k]) if "length_before" in d else length,
            length_after=float(d["length_after"][k]) if "length_after" in d else length,
            smoothed=bool(d["smoothed"][k]) if "smoothed" in d else False))
    return out


def _world_fields(d: dict, k: int, m: int, where: str) -> dict:
    """Instance ``k``'s boxes and moving cylinders as ``Scenario`` keyword arguments; a count
    beyond its array, a non-finite or non-positive size, path times that do not increase, or
    obstacle ids that do not number 0 .. M-1 once each raise ``InputError`` naming the field."""
    nb, nv = int(d["n_boxes"][k]), int(d["n_movers"][k])
    for name, n, arr in (("n_boxes", nb, d["boxes"]), ("n_movers", nv, d["mover_radii"])):
        if not 0 <= n <= arr.shape[1]:
            raise InputError(f"{where}: {name}: {n} is outside 0 .. {arr.shape[1]}")
    boxes = d["boxes"][k, :nb].reshape(nb, 5).copy()
    if not np.all(np.isfinite(boxes)) or np.any(boxes[:, 2:4] <= 0):
        raise InputError(f"{where}: boxes: every box needs finite [cx, cy, w, h, angle] with w, h > 0")
    radii = d["mover_radii"][k, :nv].copy()
    if not np.all(np.isfinite(radii) & (radii > 0)):
        raise InputError(f"{where}: mover_radii: every radius must be finite and > 0")
    paths = []
    for j in range(nv):
        q = int(d["mover_points"][k, j])
        p = d["mover_paths"][k, j, :q].reshape(q, 3).copy() if 1 <= q <= d["mover_paths"].shape[2] else None
        if p is None or not np.all(np.isfinite(p)) or p[0, 0] < 0 or np.any(np.diff(p[:, 0]) <= 0):
            raise InputError(f"{where}: mover_paths: mover {j}: expected 1 .. {d['mover_paths'].shape[2]} "
                             f"finite [t, x, y] points, times >= 0 and increasing")
        paths.append(p)
    ids = d["obstacle_ids"][k, :m + nb + nv].astype(np.int64)
    if len(ids) != m + nb + nv or not np.array_equal(np.sort(ids), np.arange(m + nb + nv)):
        raise InputError(f"{where}: obstacle_ids: must number the instance's {m + nb + nv} obstacles "
                         f"0 .. {m + nb + nv - 1} once each")
    return dict(boxes=boxes, mover_radii=radii, mover_paths=tuple(paths), cylinder_ids=ids[:m],
                box_ids=ids[m:m + nb], mover_ids=ids[m + nb:])
