"""The cylinder twins of box scenarios that the benchmarks time against (scripts/bench_pp.py)."""
import importlib.util
import sys
from pathlib import Path

import numpy as np

from pdmsim.generators import generate
from pdmsim.geometry import box_signed_distance

ROOT = Path(__file__).resolve().parents[1]


def _bench_pp():
    sys.path.insert(0, str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location("bench_pp", ROOT / "scripts" / "bench_pp.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_row_twin_covers_every_box_and_keeps_the_wall_closed():
    """Every point of every box lies in one of its row's cylinders (the wall still blocks),
    each cylinder is centred on a box with a radius of at most the short side over sqrt 2, and
    the twin has static cylinders only; the equal-area twin's single disc leaves much of a
    shelf uncovered (it compares with a narrower obstacle)."""
    bp = _bench_pp()
    scn = generate("warehouse", seed=5000)
    rows, area = bp.boxes_as_cylinder_rows(scn), bp.boxes_as_cylinders(scn)
    assert rows is not None and area is not None
    assert rows.n_boxes == 0 and rows.n_movers == 0 and rows.n_obstacles > 4 * scn.n_boxes
    rng = np.random.default_rng(0)
    for box in scn.boxes:
        cx, cy, w, h, a = box
        u = rng.uniform(-0.5, 0.5, (400, 2)) * [w, h]
        c, s = np.cos(a), np.sin(a)
        pts = np.array([cx, cy]) + u @ np.array([[c, s], [-s, c]])
        assert np.all(box_signed_distance(pts, box[None])[:, 0] <= 1e-12)  # the samples are in the box

        def covered(twin):
            d = np.linalg.norm(pts[:, None] - twin.obstacle_centers[None], axis=-1) - twin.obstacle_radii[None]
            return np.any(d <= 1e-12, axis=1)

        assert covered(rows).all()
        assert covered(area).mean() < 0.9
    near = box_signed_distance(rows.obstacle_centers, scn.boxes).min(axis=1)
    assert np.all(near <= 0)  # every cylinder's centre is on its box
    short = scn.boxes[:, 2:4].min(axis=1)
    assert np.all(rows.obstacle_radii <= short.max() / np.sqrt(2) + 1e-12)


def test_row_twin_of_a_scenario_without_boxes_holds_the_movers_still():
    bp = _bench_pp()
    scn = generate("crossing", seed=5000)
    twin = bp.boxes_as_cylinder_rows(scn)
    assert twin is not None and twin.n_movers == 0
    assert np.allclose(twin.obstacle_centers[-scn.n_movers:], scn.mover_centers([0.0])[0])
