"""``pdmsim check --margins``: the referee with every radius grown by the tracker's margins."""
import json

import numpy as np

from pdmsim.cli import main
from pdmsim.scenario import Scenario
from pdmsim.margins import tracking_margins
from conftest import scenario_dict

H = 21
GAP = 0.002  # [m] between the two discs as they pass: above 0, below the two margins (2 x 1.7 mm)


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def passing_scenario() -> dict:
    """Two robots (r = 0.05 m) passing each other on parallel lanes GAP apart, far from walls."""
    lane = 0.45 + 0.1 + GAP
    return scenario_dict(obstacles=[], agents=[
        {"start": [0.1, 0.45], "goal": [0.9, 0.45], "radius": 0.05, "vmax": 0.8},
        {"start": [0.9, lane], "goal": [0.1, lane], "radius": 0.05, "vmax": 0.8}])


def plan_file(d: dict, bow: float) -> dict:
    """Straight lanes, agent 1's bowed away from agent 0 by ``bow`` [m] at mid-horizon."""
    s = np.linspace(0.0, 1.0, H)[:, None]
    a0, a1 = (np.asarray(ag["start"]) + s * (np.asarray(ag["goal"]) - ag["start"]) for ag in d["agents"])
    a1[:, 1] += bow * np.sin(np.pi * s[:, 0])
    return {"format": "pdmsim.plan/1", "scenario": d["name"], "method": "hand", "dt": d["dt"],
            "trajectories": [a0.tolist(), a1.tolist()]}


def test_margins_catch_a_pass_closer_than_the_tracker_bound(tmp_path, capsys, write_json):
    d = passing_scenario()
    m = tracking_margins(Scenario.from_dict(d))
    assert 0 < GAP < m.sum()  # the premise: closer than both margins, apart at the radii
    scn, plan = write_json(d, "s.json"), write_json(plan_file(d, 0.0), "p.json")
    code, out, _ = run(capsys, "check", scn, plan)
    assert code == 0 and out.startswith("feasible")
    code, out, _ = run(capsys, "check", scn, plan, "--margins")
    assert code == 1 and out.startswith("INFEASIBLE") and "agents 0 and 1" in out
    assert f"{1e3 * m[0]:.3g} to {1e3 * m[0]:.3g} mm" in out
    code, out, _ = run(capsys, "check", scn, plan, "--margins", "--json")
    r = json.loads(out)
    assert code == 1 and r["feasible"] is False and r["violations"]["agent_agent"] > 0
    assert np.isclose(r["margins"]["min"], m.min()) and np.isclose(r["margins"]["max"], m.max())
    code, out, _ = run(capsys, "check", scn, plan, "--json")
    assert code == 0 and "margins" not in json.loads(out)


def test_margins_pass_a_plan_that_keeps_them(tmp_path, capsys, write_json):
    d = passing_scenario()
    scn, plan = write_json(d, "s.json"), write_json(plan_file(d, 0.01), "p.json")  # 12 mm apart
    for extra in ((), ("--margins",)):
        code, out, _ = run(capsys, "check", scn, plan, *extra)
        assert code == 0 and out.startswith("feasible"), out
    code, out, _ = run(capsys, "check", scn, plan, "--margins", "--json")
    assert code == 0 and json.loads(out)["feasible"] is True


def test_margins_rest_aware_at_a_tight_start(tmp_path, capsys, write_json):
    """A start closer to a wall than its margin: the margin there is capped to the clearance,
    so a plan that waits at that start is feasible with margins, as in the bench (the
    plan-independent margins would hold it to the full margin at waypoints 1-2)."""
    d = passing_scenario()
    d["agents"][0]["start"] = [0.0505, 0.45]  # 0.5 mm from the left wall, below the margin
    traj = plan_file(d, 0.01)
    start, goal = (np.asarray(d["agents"][0][k]) for k in ("start", "goal"))
    p0 = np.empty((H, 2))
    p0[:3] = start  # rests at its start for 3 waypoints, then goes straight to its goal
    p0[3:] = start + np.linspace(0.0, 1.0, H - 3)[:, None] * (goal - start)
    traj["trajectories"][0] = p0.tolist()
    scn, plan = write_json(d, "s.json"), write_json(traj, "p.json")
    code, out, _ = run(capsys, "check", scn, plan, "--margins", "--json")
    r = json.loads(out)
    assert code == 0 and r["feasible"] is True, out
    assert np.isclose(r["margins"]["min"], 0.0005)
