"""The command's contract: exit codes, one-line errors, no partial output files."""
import json
import subprocess
import sys

import pytest

from pdmsim.cli import main
from conftest import scenario_dict


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, needle):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and needle in lines[0], err


def test_plan_straight_then_check(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan = tmp_path / "p.json"
    code, out, _ = run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    assert code == 1 and plan.exists()   # the swap collides head-on: written, but exit 1
    d = json.loads(plan.read_text())
    assert d["format"] == "pdmsim.plan/1" and d["method"] == "straight" and d["info"]["feasible"] is False
    code, out, _ = run(capsys, "check", scn, plan, "--json")
    r = json.loads(out)
    assert code == 1 and r["feasible"] is False and r["violations"]["agent_agent"] > 0
    assert set(r) >= {"feasible", "violation_rate", "max_violation", "violations", "constraints",
                      "continuous_collisions", "path_length"}
    code, out, _ = run(capsys, "check", scn, plan)
    assert code == 1 and out.startswith("INFEASIBLE") and "agents 0 and 1" in out


def test_check_feasible_exit_zero(tmp_path, capsys, write_json):
    d = scenario_dict(obstacles=[])
    d["agents"][1].update(start=[0.1, 0.9], goal=[0.9, 0.9])
    scn = write_json(d, "s.json")
    plan = tmp_path / "p.json"
    code, *_ = run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    assert code == 0
    code, out, _ = run(capsys, "check", scn, plan)
    assert code == 0 and out.startswith("feasible")


BAD_SCENARIOS = {
    "malformed": ('{"format": "pdmsim.scenario/1",', "malformed JSON"),
    "nan": (json.dumps(scenario_dict()).replace('"dt": 0.1', '"dt": NaN'), "non-finite"),
    "unknown key": (json.dumps({**scenario_dict(), "speed": 2}), "unknown key 'speed'"),
    "wrong format": (json.dumps(scenario_dict(format="x")), "format"),
    "agent in obstacle": (json.dumps(scenario_dict(obstacles=[{"center": [0.1, 0.5], "radius": 0.1}])),
                          "agent 0: start overlaps obstacle 0"),
}


from test_scenario import BAD  # noqa: E402  every refused class, reused through the command

BAD_SCENARIOS.update({label: (json.dumps(d), needle) for label, d, needle in BAD})


@pytest.mark.parametrize("case", sorted(BAD_SCENARIOS))
def test_bad_scenario_exit_2_no_output(case, tmp_path, capsys, write_json):
    text, needle = BAD_SCENARIOS[case]
    scn = write_json(text, "bad.json")
    out_file = tmp_path / "plan.json"
    code, _, err = run(capsys, "plan", scn, "--method", "straight", "-o", out_file)
    assert_one_line_error(code, err, needle)
    assert "bad.json" in err
    assert not out_file.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]  # no temp file left either


def test_bad_plan_exit_2(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    traj = [[[0.1, 0.5]] * 21, [[0.9, 0.5]] * 21]
    base = {"format": "pdmsim.plan/1", "scenario": "t", "method": "x", "dt": 0.1}
    cases = [
        ({**base, "trajectories": traj[:1]}, "1 agents, the scenario has 2"),
        ({**base, "trajectories": [t[:5] for t in traj]}, "5 waypoints"),
        ({**base, "trajectories": [traj[0], traj[1][:4]]}, "agent 1: 4 waypoints"),
        ({**base, "dt": 0.2, "trajectories": traj}, "dt"),
        ({**base, "trajectories": traj, "bogus": 1}, "unknown key 'bogus'"),
        ({**base, "trajectories": [traj[0], [[0.9, "a"]] * 21]}, "agent 1: waypoint 0"),
    ]
    for plan, needle in cases:
        p = write_json(plan, "plan.json")
        code, _, err = run(capsys, "check", scn, p)
        assert_one_line_error(code, err, needle)


def test_usage_errors_are_one_line(capsys, write_json):
    code, _, err = run(capsys, "plan")
    assert_one_line_error(code, err, "required")
    code, _, err = run(capsys, "nonsense")
    assert_one_line_error(code, err, "invalid choice")
    scn = write_json(scenario_dict(), "s.json")
    code, _, err = run(capsys, "plan", scn, "--method", "pdm", "--samples", "0", "-o", "x.json")
    assert_one_line_error(code, err, "--samples")


def test_unwritable_output_is_exit_2(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = run(capsys, "plan", scn, "--method", "straight", "-o", blocker / "sub" / "p.json")
    assert_one_line_error(code, err, "file")


def test_entry_point_runs_as_a_process(write_json):
    scn = write_json("{", "s.json")
    p = subprocess.run([sys.executable, "-m", "pdmsim", "check", str(scn), str(scn)],
                       capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr


def test_generate_is_reproducible_and_valid(tmp_path, capsys):
    from pdmsim.scenario import load_scenario

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for f in (a, b):
        code, *_ = run(capsys, "generate", "circle-swap", "--seed", 4, "--agents", 6, "-o", f)
        assert code == 0
    assert a.read_text() == b.read_text()
    s = load_scenario(a)
    assert s.n_agents == 6 and s.family == "circle-swap"
    code, _, err = run(capsys, "generate", "no-such-family", "-o", tmp_path / "c.json")
    assert_one_line_error(code, err, "no-such-family")
    assert not (tmp_path / "c.json").exists()


@pytest.mark.parametrize("extra", [[], ["--method", "alm", "--qp-solver", "clarabel"]])
def test_project_repairs_a_colliding_plan(tmp_path, capsys, write_json, extra):
    scn = write_json(scenario_dict(), "s.json")
    plan, out = tmp_path / "p.json", tmp_path / "q.json"
    assert run(capsys, "plan", scn, "--method", "straight", "-o", plan)[0] == 1  # head-on swap
    code, stdout, _ = run(capsys, "project", scn, plan, *extra, "-o", out)
    assert code == 0 and "feasible" in stdout
    d = json.loads(out.read_text())
    assert d["info"]["feasible"] is True and d["info"]["certificate"]["feasible"] is True
    code, stdout, _ = run(capsys, "check", scn, out, "--json")
    assert code == 0 and json.loads(stdout)["feasible"] is True  # the referee agrees


def test_project_bad_qp_solver_is_exit_2_and_writes_nothing(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan, out = tmp_path / "p.json", tmp_path / "q.json"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    code, _, err = run(capsys, "project", scn, plan, "--method", "alm", "--qp-solver", "gurobi", "-o", out)
    assert_one_line_error(code, err, "--qp-solver")
    assert not out.exists()
