"""The fleet-size benchmark's projection stages (scripts/bench_scale.py, bench_scale_projection.py)."""
import importlib.util
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    sys.path.insert(0, str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_warm_stage_projects_a_perturbed_plan_from_the_cold_result():
    """The perturbation is seeded and keeps every start and goal; the warm stage's projection
    starts at the cold result and certifies (by the referee with the margins), and the stage
    reports its own time and CPU, not the cold projection's."""
    bsp = _load("bench_scale_projection")
    free = bsp.free_instance(16)
    assert free.n_agents == 16 and free.n_obstacles == 0
    P = free.straight_line()
    Q = bsp.perturbed(P)
    np.testing.assert_array_equal(Q, bsp.perturbed(P))
    np.testing.assert_array_equal(Q[:, [0, -1]], P[:, [0, -1]])
    moved = np.abs(Q[:, 1:-1] - P[:, 1:-1])
    assert 0 < moved.mean() < 3 * bsp.WARM_SIGMA_M
    row = bsp.st_project_free_warm(free, 60.0, None)
    assert row["feasible"] and "start warm" in row["note"] and "plan" not in row
    assert 0 < row["cpu"] and 0 < row["time"]
    cold = bsp.st_project_free(free, 60.0, None)
    assert cold["feasible"] and "start input" in cold["note"]


def test_every_projection_stage_is_a_stage_of_the_script_with_a_hard_stop():
    bs = _load("bench_scale")
    for stage in _load("bench_scale_projection").RUNNERS:
        assert stage in bs.STAGES and stage in bs.RUNNERS and stage in bs.PLANNING
    assert bs.stage_limit("project-free-warm", 60.0) == 120.0 and bs.stage_limit("project-free", 60.0) == 60.0


def test_several_instances_are_reported_by_their_medians():
    """--seeds: one row per stage from the instances' rows, the medians of time, CPU, outer
    iterations and CPU per iteration; infeasible when one instance is; a failed instance is
    named and left out of the medians."""
    bsp = _load("bench_scale_projection")
    rows = [{"time": 1.0, "cpu": 0.5, "outer": 10, "feasible": True, "peak": 70.0, "grew": 1.0},
            {"time": 3.0, "cpu": 2.0, "outer": 20, "feasible": False, "peak": 90.0, "grew": 3.0},
            {"time": 2.0, "cpu": 0.9, "outer": 30, "feasible": True, "peak": 80.0, "grew": 2.0}]
    r = bsp.median_row(rows, [5, 6, 7])
    assert (r["time"], r["cpu"], r["outer"], r["peak"]) == (2.0, 0.9, 20.0, 80.0)
    assert r["cpu_per_outer"] == 0.05 and r["feasible"] is False
    assert [x["seed"] for x in r["runs"]] == [5, 6, 7] and "seed 6" in r["note"]
    r = bsp.median_row(rows[:2] + [{"time": None, "note": "killed after 120 s"}], [5, 6, 7])
    assert r["time"] == 2.0 and r["feasible"] is False and "killed after 120 s" in r["note"]
    assert bsp.median_row([{"time": None, "note": "x"}], [5])["time"] is None
    bs = _load("bench_scale")
    assert set(bsp.SEEDED) <= set(bs.STAGES)
