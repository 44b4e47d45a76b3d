"""The benchmark runner (pdmsim.bench, pdmsim bench), the suites and the ORCA peer."""
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import scenario_dict
from pdmsim.bench.runner import read_rows, run_bench, run_one, unavailable_reason
from pdmsim.bench.suites import SUITE_FORMAT, SUITES_DIR, load_suite, suite_text
from pdmsim.constraints import check
from pdmsim.dataset import instance_seed
from pdmsim.errors import InputError
from pdmsim.execute import simulate
from pdmsim.margins import resolve_margins
from pdmsim.scenario import Scenario
from planners.classical.orca import cylinder_polygon, plan_orca


def tiny_suite(tmp_path):
    """Two small instances: an open swap, and one with a cylinder between the agents."""
    a = scenario_dict(name="tiny-00", obstacles=[])
    b = scenario_dict(name="tiny-01")
    b["obstacles"] = [{"center": [0.5, 0.45], "radius": 0.06}]
    path = tmp_path / "tiny.json"
    path.write_text(suite_text({"format": SUITE_FORMAT, "name": "tiny", "scenarios": [a, b]}))
    return path


def test_runner_rows_and_summary_match_check_and_simulate(tmp_path):
    suite = tiny_suite(tmp_path)
    out = tmp_path / "out"
    res = run_bench([str(suite)], ["straight", "pp"], out, workers=2, progress=False)
    rows = read_rows(out / "rows.jsonl")
    assert len(rows) == 4 and res["rows_this_run"] == 4
    assert len((out / "rows.csv").read_text().splitlines()) == 5
    from planners.registry import plan

    scns = load_suite(str(suite)).scenarios
    for r in rows:
        scn = scns[r["index"]]
        assert r["seed"] == instance_seed(0, r["index"])
        traj = plan(r["method"], scn, seed=r["seed"]).trajectories
        rep = check(scn, traj)
        ex = simulate(scn, traj).to_json()
        assert r["success"] == rep.feasible
        assert r["success_margin"] == check(scn, traj, margins=resolve_margins(scn)).feasible
        assert r["violation_rate"] == pytest.approx(rep.violation_rate)
        assert r["path_length"] == pytest.approx(rep.path_length)
        assert r["contacts"] == ex["contacts"]
        assert r["goals_reached"] == ex["goals_reached"]
        assert r["min_clearance_agent_agent"] == pytest.approx(ex["min_clearance"]["agent_agent"])
        assert r["plan_cpu_time_s"] >= 0.0 and (r["method"] != "pp" or r["plan_cpu_time_s"] > 0.0)
    # the straight lines collide (positive control), pp's plans do not
    assert all(not r["success"] and r["contacts"] > 0 for r in rows if r["method"] == "straight")
    assert all(r["success"] and r["contacts"] == 0 for r in rows if r["method"] == "pp")
    summary = {s["method"]: s for s in json.loads((out / "summary.json").read_text())["summary"]}
    for m in ("straight", "pp"):
        mine = [r for r in rows if r["method"] == m]
        s = summary[m]
        assert s["instances"] == 2
        assert s["success"] == pytest.approx(50.0 * sum(r["success"] for r in mine))
        assert s["violation_rate"] == pytest.approx(np.mean([r["violation_rate"] for r in mine]))
        assert s["contacts_mean"] == pytest.approx(np.mean([r["contacts"] for r in mine]))
        assert s["cpu_time_median_s"] == pytest.approx(np.median([r["plan_cpu_time_s"] for r in mine]))
        assert s["length_ratio"] == pytest.approx(np.mean([r["path_length"] / r["straight_length"]
                                                           for r in mine]))
    assert "| tiny | pp |" in (out / "summary.md").read_text()


def test_resume_skips_finished_rows(tmp_path):
    suite = tiny_suite(tmp_path)
    out = tmp_path / "out"
    run_bench([str(suite)], ["straight"], out, workers=1, progress=False)
    again = run_bench([str(suite)], ["straight"], out, workers=1, progress=False)
    assert again["rows_this_run"] == 0 and again["skipped_done"] == 2
    # a killed run: one row lost, the last line torn
    lines = (out / "rows.jsonl").read_text().splitlines()
    (out / "rows.jsonl").write_text(lines[0] + "\n" + lines[1][:17])
    third = run_bench([str(suite)], ["straight"], out, workers=1, progress=False)
    assert third["rows_this_run"] == 1 and third["rows"] == 2
    assert {r["instance"] for r in read_rows(out / "rows.jsonl")} == {"tiny-00", "tiny-01"}
    with pytest.raises(InputError, match="another --seed"):
        run_bench([str(suite)], ["straight"], out, workers=1, seed=5, progress=False)


def test_time_limit_reaches_every_plan_and_a_resume_needs_the_same(tmp_path, monkeypatch):
    import dataclasses

    import planners.registry as registry

    got = []
    pp = registry.entry("pp")

    def recording(scn, seed, **options):
        got.append(options.get("time_limit"))
        return pp.run(scn, seed, **options)

    monkeypatch.setitem(registry._TABLE, "pp", dataclasses.replace(pp, run=recording))
    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    res = run_bench([str(suite)], ["pp", "straight"], out, workers=1, time_limit=7.5, progress=False)
    assert got == [7.5, 7.5] and res["time_limit_s"] == 7.5
    assert {r["time_limit_s"] for r in read_rows(out / "rows.jsonl")} == {7.5}
    with pytest.raises(InputError, match="another --time-limit"):
        run_bench([str(suite)], ["pp"], out, workers=1, progress=False)
    again = run_bench([str(suite)], ["pp"], out, workers=1, time_limit=7.5, progress=False)
    assert again["rows_this_run"] == 0 and got == [7.5, 7.5]
    with pytest.raises(InputError, match="--time-limit"):
        run_bench([str(suite)], ["pp"], tmp_path / "o2", workers=1, time_limit=0, progress=False)


def test_unavailable_method_is_reported_not_fatal(tmp_path, monkeypatch):
    import dataclasses

    import planners.registry as registry

    def missing(scn, seed, **options):
        raise InputError("--method pdm: no trained checkpoint in assets/")

    monkeypatch.setitem(registry._TABLE, "pdm", dataclasses.replace(registry.entry("pdm"), run=missing))
    out = tmp_path / "out"
    res = run_bench([str(tiny_suite(tmp_path))], ["straight", "pdm"], out, workers=2, progress=False)
    assert "checkpoint" in res["unavailable"]["pdm"]
    assert {r["method"] for r in read_rows(out / "rows.jsonl")} == {"straight"}
    assert [s["method"] for s in res["summary"]] == ["straight"]


def test_row_counts_every_obstacle_kind():
    d = scenario_dict(name="mixed")
    d["obstacles"] = [{"center": [0.5, 0.45], "radius": 0.06},
                      {"shape": "box", "center": [0.5, 0.8], "size": [0.1, 0.05]}]
    row = run_one(("mixed", 0, "straight", 0, None, d))
    assert row["n_obstacles"] == 2


def test_unavailable_reason_names_the_method_once(tmp_path, monkeypatch, capsys):
    import dataclasses

    import planners.registry as registry
    from pdmsim.cli import main

    assert unavailable_reason("orca", ImportError("no module named rvo2")) == "no module named rvo2"
    assert unavailable_reason("pdm", InputError("pdm: no checkpoint")) == "no checkpoint"

    def missing(scn, seed, **options):
        raise InputError("--method pdm: no trained checkpoint in assets/")

    monkeypatch.setitem(registry._TABLE, "pdm", dataclasses.replace(registry.entry("pdm"), run=missing))
    out = tmp_path / "out"
    assert main(["bench", str(tiny_suite(tmp_path)), "--methods", "straight,pdm", "--workers", "1",
                 "--no-progress", "-o", str(out)]) == 0
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("unavailable")]
    assert lines == ["unavailable: pdm: no trained checkpoint in assets/"]


def test_cli_bench_bad_method_is_exit_2_with_no_output(tmp_path, capsys):
    from pdmsim.cli import main

    out = tmp_path / "out"
    assert main(["bench", str(tiny_suite(tmp_path)), "--methods", "straight,nope", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0]
    assert not out.exists()
    assert main(["bench", "NO_SUCH_SUITE", "--methods", "straight", "-o", str(out)]) == 2
    assert not out.exists()


def test_cli_bench_writes_table_and_plots(tmp_path, capsys):
    from pdmsim.cli import main

    out = tmp_path / "out"
    assert main(["bench", str(tiny_suite(tmp_path)), "--methods", "straight", "--workers", "1",
                 "--no-progress", "--plots", "-o", str(out)]) == 0
    assert "| tiny | straight | 2 |" in capsys.readouterr().out
    assert (out / "plots" / "tiny.png").stat().st_size > 1000


def test_shipped_suites_are_seeded_and_outside_training_seeds():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_suites", SUITES_DIR.parents[1] / "scripts" / "make_suites.py")
    ms = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ms)
    for name, (family, base, n, m, _) in ms.SUITES.items():
        s = load_suite(name)
        assert s.header["base_seed"] == base >= ms.SUITE_SEED_MIN
        assert len(s.scenarios) >= 20 and all(x.n_agents == n for x in s.scenarios)
        assert all(x.family == family for x in s.scenarios)
    assert load_suite("AS2").scenarios[0].n_agents >= 32
    # the first file regenerates byte-identically (all of them: scripts/make_suites.py --check)
    assert (SUITES_DIR / "NC1.json").read_text() == suite_text(ms.build_suite("NC1"))


# ------------------------------------------------------------------ ORCA (real pyrvo)

def test_orca_swap_reaches_goals_without_collision():
    scn = Scenario.from_dict(scenario_dict(obstacles=[], horizon=40))
    res = plan_orca(scn, seed=0)
    P = res.trajectories
    assert P.shape == (scn.n_agents, scn.horizon, 2)
    assert np.array_equal(P[:, 0], scn.starts) and np.array_equal(P[:, -1], scn.goals)
    assert res.solved
    assert check(scn, P).feasible
    assert check(scn, P, margins=resolve_margins(scn)).feasible
    # the swap is a real avoidance manoeuvre, not a straight line
    assert np.abs(P[:, :, 1] - 0.5).max() > scn.radii.sum() / 2
    assert simulate(scn, P).contacts == 0


def test_orca_goes_around_a_cylinder_and_misses_unreachable_goals():
    d = scenario_dict(horizon=40)
    d["agents"] = d["agents"][:1]
    d["obstacles"] = [{"center": [0.5, 0.5], "radius": 0.08}]
    scn = Scenario.from_dict(d)
    res = plan_orca(scn, seed=3)
    rep = check(scn, res.trajectories)
    assert rep.violations["agent_obstacle"] == 0 and rep.continuous_collisions == 0
    # a horizon that only the straight line fits: the detour ends short, and check says so
    short = Scenario.from_dict({**d, "horizon": 11})
    res = plan_orca(short, seed=3)
    assert not res.solved and res.trajectories.shape == (1, 11, 2)
    assert check(short, res.trajectories).violations["endpoints"] == 1


def test_cylinder_polygon_contains_the_disc():
    poly = cylinder_polygon(np.array([0.3, 0.2]), 0.05, sides=16)
    mid = 0.5 * (poly + np.roll(poly, -1, axis=0))  # edge midpoints: the polygon's closest points
    assert np.linalg.norm(mid - [0.3, 0.2], axis=1).min() >= 0.05 - 1e-12
    # counter-clockwise (RVO2's convention for solid obstacles)
    x, y = poly[:, 0], poly[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_a_plan_with_non_finite_waypoints_is_not_a_success():
    from pdmsim.bench.runner import evaluate

    scn = Scenario.from_dict(scenario_dict(obstacles=[]))
    P = scn.straight_line()
    P[0, 5] = np.nan
    row = evaluate(scn, P)
    assert row["planned"] and not row["success"] and not row["executed_ok"]
    assert "non-finite" in row["reason"] and row["contacts"] is None


def test_ray_executor_gives_the_rows_of_the_process_pool(tmp_path):
    pytest.importorskip("ray")
    suite = str(tiny_suite(tmp_path))
    a = run_bench([suite], ["straight"], tmp_path / "a", workers=2, progress=False)
    b = run_bench([suite], ["straight"], tmp_path / "b", workers=2, progress=False, executor="ray")
    assert b["executor"] == "ray" and b["rows_this_run"] == 2
    strip = lambda rows: sorted(({k: v for k, v in r.items() if not k.endswith("time_s")}  # noqa: E731
                                 for r in rows), key=lambda r: r["instance"])
    assert strip(read_rows(tmp_path / "a" / "rows.jsonl")) == strip(read_rows(tmp_path / "b" / "rows.jsonl"))
    with pytest.raises(InputError, match="executor"):
        run_bench([suite], ["straight"], tmp_path / "c", executor="dask", progress=False)


def test_ray_address_runs_the_rows_on_a_running_cluster(tmp_path):
    """--ray-address connects to a cluster started by ``ray start --head`` (here one node on
    this machine) and gives the rows a local run gives; a wrong address is a clear error."""
    pytest.importorskip("ray")
    import shutil
    import socket
    import subprocess
    import sys

    from pdmsim.cli import main

    ray_cli = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    with socket.socket() as s:  # a free port for the head node
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    suite = str(tiny_suite(tmp_path))
    head = [ray_cli, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2",
            "--include-dashboard=false", "--disable-usage-stats"]
    subprocess.run(head, check=True, capture_output=True, timeout=120)
    try:
        b = run_bench([suite], ["straight"], tmp_path / "b", progress=False, executor="ray",
                      ray_address=f"127.0.0.1:{port}")
    finally:
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True, timeout=120)
    a = run_bench([suite], ["straight"], tmp_path / "a", workers=1, progress=False)
    assert b["rows_this_run"] == 2
    strip = lambda rows: sorted(({k: v for k, v in r.items() if not k.endswith("time_s")}  # noqa: E731
                                 for r in rows), key=lambda r: r["instance"])
    assert strip(read_rows(tmp_path / "a" / "rows.jsonl")) == strip(read_rows(tmp_path / "b" / "rows.jsonl"))
    with pytest.raises(InputError, match="needs --executor ray"):
        run_bench([suite], ["straight"], tmp_path / "c", ray_address="127.0.0.1:1", progress=False)
    assert main(["bench", suite, "--methods", "straight", "--executor", "ray", "--ray-address",
                 f"127.0.0.1:{port}", "--no-progress", "-o", str(tmp_path / "d")]) == 2
    assert not (tmp_path / "d" / "summary.json").exists()


def test_a_users_own_scenarios_are_suites_too(tmp_path, capsys):
    """A folder of scenario files is a suite named after it; scenario files given one by one
    are the suite 'scenarios'; both plan the same instances as the suite file holding them."""
    from pdmsim.cli import main
    from pdmsim.bench.suites import load_suites

    mine = tmp_path / "mine"
    mine.mkdir()
    a = scenario_dict(name="tiny-00", obstacles=[])
    b = scenario_dict(name="tiny-01")
    b["obstacles"] = [{"center": [0.5, 0.45], "radius": 0.06}]
    (mine / "b.json").write_text(json.dumps(b))
    (mine / "a.json").write_text(json.dumps(a))
    suites = load_suites([str(mine), str(mine / "b.json"), str(tiny_suite(tmp_path))])
    assert [(s.name, [x.name for x in s.scenarios]) for s in suites] == [
        ("mine", ["tiny-00", "tiny-01"]), ("tiny", ["tiny-00", "tiny-01"]), ("scenarios", ["tiny-01"])]
    out = tmp_path / "out"
    assert main(["bench", str(mine), str(mine / "a.json"), "--methods", "straight", "--workers", "1",
                 "--no-progress", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| mine | straight | 2 |" in printed and "| scenarios | straight | 1 |" in printed
    by_suite = {}
    for r in read_rows(out / "rows.jsonl"):
        by_suite.setdefault(r["suite"], []).append((r["instance"], r["seed"], r["violation_rate"]))
    # the same scenario at the same index gets the same seed and the same figures in either suite
    assert sorted(by_suite["mine"])[0] == by_suite["scenarios"][0]
    # a file that is neither a suite nor a scenario, and a folder holding one, are refused
    (mine / "c.json").write_text(json.dumps({"format": "pdmsim.plan/1"}))
    for arg in (mine / "c.json", mine):
        assert main(["bench", str(arg), "--methods", "straight", "-o", str(tmp_path / "o2")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "c.json" in err[0] and "format" in err[0]
    assert not (tmp_path / "o2").exists()


def test_rows_name_where_a_route_came_from_and_the_summary_counts_the_own_ones(tmp_path):
    """A projection's row names its certificate's start and the summary gives the share of
    plans from the method's own start; a planner that says nothing gets None, not 0 %."""
    from pdmsim.bench.report import own_start

    suite = str(tiny_suite(tmp_path))
    out = run_bench([suite], ["project", "straight"], tmp_path / "o", workers=1, progress=False)
    rows = read_rows(tmp_path / "o" / "rows.jsonl")
    proj = [r for r in rows if r["method"] == "project"]
    assert proj and all(r["start"] in ("input", "rerouted", "prioritized") for r in proj)
    assert all(r["start"] is None for r in rows if r["method"] == "straight")
    by = {s["method"]: s for s in out["summary"]}
    assert by["straight"]["own_start"] is None and by["project"]["own_start"] is not None
    planted = [{"start": "sample"}, {"start": "rerouted"}, {"start": "prioritized"}, {"start": None}]
    assert own_start(planted) == 100.0 / 3 and own_start([{"start": None}]) is None
