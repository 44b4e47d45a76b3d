"""The command's contract: exit codes, one-line errors, no partial output files."""
import json
import subprocess
import sys

import numpy as np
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
        ({**base, "trajectories": [traj[0], [[0.9, 10**400]] + traj[1][1:]]}, "agent 1: waypoint 0"),
        ({**base, "trajectories": [traj[0], traj[1][:3] + [[1e300, 0.5]] + traj[1][4:]]},
         "limit |x| <= 1e+06"),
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


def test_outputs_only_where_given(tmp_path, capsys, write_json):
    """A missing output folder is an error (not created); an existing output that is not a
    regular file is refused; nothing else appears in the folder."""
    import os

    scn = write_json(scenario_dict(), "s.json")
    blocker = tmp_path / "file"
    blocker.write_text("")
    (tmp_path / "adir").mkdir()
    os.symlink(tmp_path / "elsewhere.json", tmp_path / "link.json")
    cases = [(tmp_path / "missing" / "p.json", "does not exist"),
             (blocker / "sub" / "p.json", "does not exist"),
             (tmp_path / "adir", "a folder"),
             (tmp_path / "link.json", "symlink"),
             ("/dev/null", "not a regular file")]
    for target, needle in cases:
        before = sorted(p.name for p in tmp_path.iterdir())
        code, _, err = run(capsys, "plan", scn, "--method", "straight", "-o", target)
        assert_one_line_error(code, err, needle)
        assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert not (tmp_path / "missing").exists() and not (tmp_path / "elsewhere.json").exists()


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


def test_full_stdout_leaves_no_output(tmp_path):
    out = tmp_path / "g.json"
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "pdmsim", "generate", "circle-swap", "-o", str(out)],
                           stdout=full, stderr=subprocess.PIPE, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr
    assert list(tmp_path.iterdir()) == []


def test_internal_error_is_exit_3_with_one_line(tmp_path, capsys, write_json, monkeypatch):
    import pdmsim.constraints

    scn = write_json(scenario_dict(), "s.json")
    plan = tmp_path / "p.json"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(pdmsim.constraints, "check", broken)
    code, _, err = run(capsys, "check", scn, plan)
    lines = err.strip().splitlines()
    assert code == 3 and len(lines) == 1 and "Traceback" not in err
    assert "ZeroDivisionError: a bug" in lines[0] and "--debug" in lines[0] and "PDMSIM_DEBUG=1" in lines[0]
    code, _, err = run(capsys, "check", scn, plan, "--debug")
    assert code == 3 and "Traceback" in err and "ZeroDivisionError" in err
    monkeypatch.setenv("PDMSIM_DEBUG", "1")
    code, _, err = run(capsys, "check", scn, plan)
    assert code == 3 and "Traceback" in err


def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    """SIGTERM after the output was prepared: exit 143, one line, and no output file."""
    import signal

    out = tmp_path / "g.json"
    script = (
        "import sys, time\n"
        "import pdmsim.cli as cli\n"
        "import pdmsim.commands.generate as gen\n"
        "real = gen.run\n"
        "def slow(a):\n"
        "    real(a)\n"
        "    print('ready', flush=True)\n"
        "    time.sleep(60)\n"
        "gen.run = slow\n"
        f"sys.exit(cli.main(['generate', 'circle-swap', '-o', {str(out)!r}]))\n")
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert "wrote" in p.stdout.readline() and p.stdout.readline().strip() == "ready"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and err.count("\n") == 1 and "SIGTERM" in err, err
    assert list(tmp_path.iterdir()) == []


def test_check_hints_at_swapped_arguments_and_notes_another_scenario(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan = tmp_path / "p.json"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    code, _, err = run(capsys, "check", plan, scn)
    assert_one_line_error(code, err, "look swapped")
    other = write_json(scenario_dict(name="other"), "o.json")
    for argv in (["check", other, plan], ["project", other, plan, "-o", tmp_path / "q.json"]):
        code, _, err = run(capsys, *argv)
        assert code in (0, 1) and "note:" in err and "'t'" in err and "'other'" in err


def test_check_lists_the_first_problems_and_counts_the_rest(tmp_path, capsys, write_json):
    d = scenario_dict(obstacles=[])
    d["agents"] = [{"start": [0.1, 0.1 + 0.1 * k], "goal": [0.9, 0.9 - 0.1 * k], "radius": 0.03,
                    "vmax": 2.0} for k in range(8)]
    scn = write_json(d, "s.json")
    plan = tmp_path / "p.json"
    assert run(capsys, "plan", scn, "--method", "straight", "-o", plan)[0] == 1
    code, out, _ = run(capsys, "check", scn, plan)
    lines = out.strip().splitlines()
    assert code == 1 and len(lines) == 12 and lines[-1].startswith("  ...and ")
    listed_and_more = 10 + int(lines[-1].split()[1])
    r = json.loads(run(capsys, "check", scn, plan, "--json")[1])
    assert listed_and_more >= r["violations"]["agent_agent"] + r["continuous_collisions"]


def test_project_exit_status_is_checks_verdict(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan, out = tmp_path / "p.json", tmp_path / "q.json"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    code, stdout, _ = run(capsys, "project", scn, plan, "--margin", "0.002", "-o", out)
    info = json.loads(out.read_text())["info"]
    check_code = run(capsys, "check", scn, out)[0]
    assert code == check_code == (0 if info["feasible"] else 1)
    assert "feasible_with_margin" in info and "|Y - X| = " in stdout.splitlines()[0]
    assert "with the margin 0.002 m" in stdout.splitlines()[1]


def test_project_says_where_the_margin_is_capped(tmp_path, capsys, write_json):
    d = scenario_dict()
    d["agents"][0]["start"] = [0.052, 0.5]  # 2 mm from the left wall
    scn = write_json(d, "s.json")
    plan, out = tmp_path / "p.json", tmp_path / "q.json"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    code, stdout, _ = run(capsys, "project", scn, plan, "--margin", "0.005", "-o", out)
    cert = json.loads(out.read_text())["info"]["certificate"]
    assert code == 0 and cert["margin"] == 0.005 and cert["margin_applied"] == pytest.approx(0.002)
    assert ("with the margin 0.005 m on every radius (down to 0.002 m near endpoints that cannot "
            "hold it): feasible") in stdout.splitlines()[1]


def test_simulate_exit_status_without_rendering(tmp_path, capsys, write_json):
    """simulate needs no GL backend without --video: exit 1 on contact, 0 without."""
    scn = write_json(scenario_dict(), "s.json")
    plan = tmp_path / "p.json"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)  # head-on swap
    code, out, _ = run(capsys, "simulate", scn, plan, "--json")
    assert code == 1 and json.loads(out)["contacts"] >= 1
    d = scenario_dict(obstacles=[])
    d["agents"][1].update(start=[0.1, 0.9], goal=[0.9, 0.9])
    apart = write_json(d, "apart.json")
    assert run(capsys, "plan", apart, "--method", "straight", "-o", plan)[0] == 0
    code, out, _ = run(capsys, "simulate", apart, plan)
    assert code == 0 and out.startswith("0 contact events")


def test_plot_command_writes_the_picture_with_the_verdict(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan, fig = tmp_path / "p.json", tmp_path / "fig.svg"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    code, out, _ = run(capsys, "plot", scn, plan, "-o", fig)
    svg = fig.read_text()
    # written either way; the exit status is check's verdict, as for every command
    assert code == 1 and "INFEASIBLE" in out and "INFEASIBLE" in svg and "goal" in svg
    code, _, err = run(capsys, "plot", scn, plan, "-o", tmp_path / "fig.jpeg")
    assert_one_line_error(code, err, ".png, .svg or .pdf")


def test_options_are_bounded_and_documented(capsys, write_json, tmp_path):
    import argparse

    from pdmsim import __version__
    from pdmsim.cli import build_parser

    scn = write_json(scenario_dict(), "s.json")
    for argv, needle in ((["plan", scn, "--method", "pp", "--seed", "-1"], "seed"),
                         (["plan", scn, "--method", "pp", "--time-limit", "nan"], "time limit"),
                         (["plan", scn, "--method", "pp", "--qp-solver", "clarabel"], "--qp-solver"),
                         (["simulate", scn, scn, "--size", "99999x10"], "size"),
                         (["demo", "--scenario", scn, "--family", "circle-swap"], "--family")):
        code, _, err = run(capsys, *argv, *(["-o", tmp_path / "x.json"] if argv[0] == "plan" else []))
        assert_one_line_error(code, err, needle)
    assert list(p.name for p in tmp_path.iterdir()) == ["s.json"]
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"pdmsim {__version__}"
    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in subs.choices.items():
        for action in sub._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, (name, action.option_strings)
                if action.default not in (None, False, argparse.SUPPRESS) and not action.required:
                    assert "default" in action.help, (name, action.option_strings)
    assert "narrow-corridor" in subs.choices["generate"].format_help()
    assert "checkpoint" in subs.choices["plan"].format_help()


def test_demo_messages_and_a_failed_demo_leaves_nothing(tmp_path, capsys, write_json, monkeypatch):
    import pdmsim.pipeline

    scn = write_json(scenario_dict(), "s.json")

    def broken(*args, **kwargs):
        raise RuntimeError("simulation broke")

    monkeypatch.setattr(pdmsim.pipeline, "simulate_and_render", broken)
    code, _, err = run(capsys, "demo", "--scenario", scn, "--method", "straight", "--out", tmp_path / "d")
    assert code == 3 and "simulation broke" in err
    assert "trying" not in err  # straight was the only method asked for
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]  # no folder, no temporary
    code, _, err = run(capsys, "demo", "--out", tmp_path / "no" / "d")
    assert_one_line_error(code, err, "does not exist")


def test_an_output_that_is_an_input_is_refused(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    before = scn.read_text()
    code, _, err = run(capsys, "plan", scn, "--method", "straight", "-o", scn)
    assert_one_line_error(code, err, "is also an input")
    assert scn.read_text() == before
    plan = tmp_path / "p.json"
    run(capsys, "plan", scn, "--method", "straight", "-o", plan)
    code, _, _ = run(capsys, "project", scn, plan, "-o", plan)  # repaired in place
    assert code == 0 and json.loads(plan.read_text())["method"].startswith("project-")


# ------------------------------------------------------------------ simulate's verdict


def _limited_scenario(**over):
    """One robot with realistic limits (amax 2 m/s^2), 0.6 m to go in 2 s."""
    d = scenario_dict(obstacles=[], horizon=21, **over)
    d["agents"] = [{"start": [0.2, 0.5], "goal": [0.8, 0.5], "radius": 0.025, "vmax": 0.5, "amax": 2.0}]
    return d


def _write_plan(tmp_path, P, name="p.json"):
    from pdmsim.plan import Plan, save_plan
    path = tmp_path / name
    save_plan(Plan("t", "test", 0.1, np.asarray(P), {}), path)
    return path


def _smooth(a, b, H=21):
    u = 0.5 - 0.5 * np.cos(np.pi * np.linspace(0, 1, H))
    return (np.asarray(a) * (1 - u[:, None]) + np.asarray(b) * u[:, None])[None]


def test_simulate_exit_0_for_a_plan_within_the_limits(tmp_path, capsys, write_json):
    scn = write_json(_limited_scenario(), "s.json")
    plan = _write_plan(tmp_path, _smooth([0.2, 0.5], [0.8, 0.5]))
    code, out, _ = run(capsys, "check", scn, plan)
    assert code == 0, out
    code, out, _ = run(capsys, "simulate", scn, plan)
    assert code == 0 and "FAILED" not in out and "goals reached 1/1" in out
    code, out, _ = run(capsys, "simulate", scn, plan, "--json")
    r = json.loads(out)
    assert code == 0 and r["verdict"] == {"ok": True, "causes": []}
    assert r["tracking_errors"][0] <= r["tracking_bounds"][0] and r["max_force_ratio"] <= 1.0
    assert 1.7 < r["goal_times_s"][0] <= 2.0 + 0.05   # within the tolerance just before the end


def test_simulate_exit_1_names_a_lost_plan(tmp_path, capsys, write_json):
    scn = write_json(_limited_scenario(), "s.json")
    # within vmax, but it starts at full speed at once: far beyond amax for a 3 N motor
    P = np.stack([np.linspace(0.2, 0.8, 21), np.full(21, 0.5)], 1)[None]
    P[0, 1:-1, 1] += 0.1 * np.sin(np.linspace(0, 6 * np.pi, 21))[1:-1]
    plan = _write_plan(tmp_path, P)
    code, out, _ = run(capsys, "simulate", scn, plan)
    failed = [line for line in out.splitlines() if line.startswith("FAILED")]
    assert code == 1 and len(failed) == 1 and failed[0].startswith("FAILED lost plan: agent 0"), out


def test_simulate_exit_1_names_a_missed_goal(tmp_path, capsys, write_json):
    scn = write_json(_limited_scenario(), "s.json")
    plan = _write_plan(tmp_path, _smooth([0.2, 0.5], [0.6, 0.5]))  # stops 0.2 m short
    code, out, _ = run(capsys, "simulate", scn, plan)
    failed = [line for line in out.splitlines() if line.startswith("FAILED")]
    assert code == 1 and failed == ["FAILED missed goal: agent 0 not within the goal tolerance at the end"], out
    code, out, _ = run(capsys, "simulate", scn, plan, "--json")
    r = json.loads(out)
    assert code == 1 and r["goal_times_s"] == [None] and r["goals_reached"] == 0
    assert r["verdict"]["causes"] == [failed[0][len("FAILED "):]]
