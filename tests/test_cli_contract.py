"""The command's contract at its corners: one test per class of input that once broke it.

Each bad input must give exit 2, one line on stderr naming the file or the option, and no
output; a signal must give 130 (Ctrl-C) or 143 (SIGTERM) with nothing written.
"""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import scenario_dict, swallowing_patch
from pdmsim.cli import main

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def refused(code, err, *needles):
    """Exit 2 with exactly one line on stderr that holds every needle."""
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, (code, err)
    assert "Traceback" not in err and all(n in lines[0] for n in needles), err


def straight_plan(tmp_path, capsys, scn_path) -> Path:
    plan = tmp_path / "p.json"
    assert run(capsys, "plan", scn_path, "--method", "straight", "-o", plan)[0] in (0, 1)
    return plan


def only(tmp_path, *names):
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)


def test_an_integer_beyond_pythons_digit_limit_is_bad_input(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan = straight_plan(tmp_path, capsys, scn)
    huge = "1" * 5000
    bad_scn = tmp_path / "huge_s.json"
    bad_scn.write_text(scn.read_text().replace('"horizon": 21', f'"horizon": {huge}'))
    bad_plan = tmp_path / "huge_p.json"
    d = json.loads(plan.read_text())
    bad_plan.write_text(json.dumps(d).replace('"info": {', f'"info": {{"x": {huge}, ', 1))
    out = tmp_path / "out.json"
    for argv, name in ((["check", bad_scn, plan], "huge_s.json"),
                       (["plan", bad_scn, "--method", "straight", "-o", out], "huge_s.json"),
                       (["simulate", scn, bad_plan], "huge_p.json"),
                       (["plot", scn, bad_plan, "-o", tmp_path / "f.png"], "huge_p.json"),
                       (["project", scn, bad_plan, "-o", out], "huge_p.json")):
        code, _, err = run(capsys, *argv)
        refused(code, err, name, "5000 digits")
    only(tmp_path, "s.json", "p.json", "huge_s.json", "huge_p.json")


@pytest.mark.parametrize("name", ["a\nb", "tab\there", "bell\x07", "lone \udcff surrogate"])
def test_a_control_character_in_a_name_is_bad_input(name, tmp_path, capsys, write_json):
    scn = write_json(json.dumps(scenario_dict(name=name)), "s.json")
    code, _, err = run(capsys, "simulate", scn, scn)
    refused(code, err, "s.json", "name", "control character")
    code, _, err = run(capsys, "generate", "circle-swap", "--name", name, "-o", tmp_path / "g.json")
    refused(code, err, "--name")
    only(tmp_path, "s.json")


def test_a_margin_that_leaves_no_room_names_the_margin_or_dt(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan = straight_plan(tmp_path, capsys, scn)
    out = tmp_path / "r.json"
    for margin in ("1000", "0.45"):  # radius 0.05 + 0.45 = half of the 1 m square
        code, _, err = run(capsys, "project", scn, plan, "--method", "ipopt", "--margin", margin, "-o", out)
        refused(code, err, "--margin", "no room")
    # a long dt makes the tracker's margin (the default) as wide: the scenario's dt is named
    for dt in (1e6, 10.0):
        d = scenario_dict(dt=dt)
        for a in d["agents"]:
            a["amax"] = 2.0
        long_scn = write_json(d, "long.json")
        traj = json.loads(plan.read_text())
        long_plan = write_json({**traj, "dt": dt}, "long_p.json")
        code, _, err = run(capsys, "project", long_scn, long_plan, "--method", "ipopt", "-o", out)
        refused(code, err, "long.json", "dt", "no room")
    only(tmp_path, "s.json", "p.json", "long.json", "long_p.json")


def test_numeric_options_out_of_range_name_the_option(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    out = tmp_path / "o"
    cases = [(["plan", scn, "--method", "pdm", "--sigma-max", "1e300", "-o", out], "sigma max"),
             (["plan", scn, "--method", "pdm", "--samples", "100000000", "-o", out], "samples"),
             (["train", "d.npz", "-o", out, "--lr", "nan"], "lr"),
             (["train", "d.npz", "-o", out, "--lr", "-1"], "lr"),
             (["train", "d.npz", "-o", out, "--channels", "100000,100000,100000"], "--channels"),
             (["project", scn, scn, "--margin", "inf", "-o", out], "margin")]
    for argv, needle in cases:
        code, _, err = run(capsys, *argv)
        refused(code, err, needle)
    only(tmp_path, "s.json")


def test_a_binary_file_as_a_plan_or_scenario_is_one_line(tmp_path, capsys, write_json):
    import numpy as np

    scn = write_json(scenario_dict(), "s.json")
    npz = tmp_path / "d.npz"
    np.savez(npz, x=np.zeros(3))
    raw = tmp_path / "raw.json"
    raw.write_bytes(bytes(range(256)))
    for argv, name in ((["check", scn, npz], "d.npz"), (["check", npz, scn], "d.npz"),
                       (["plot", scn, raw, "-o", tmp_path / "f.png"], "raw.json")):
        code, _, err = run(capsys, *argv)
        refused(code, err, name)
        assert "codec" not in err
    only(tmp_path, "s.json", "d.npz", "raw.json")


def test_a_missing_checkpoint_is_refused_before_anything_loads(tmp_path, write_json):
    scn = write_json(scenario_dict(), "s.json")
    code = ("import sys; from pdmsim.cli import main; "
            f"c = main(['plan', {str(scn)!r}, '--method', 'pdm', '--checkpoint', 'nope.pt', "
            f"'-o', {str(tmp_path / 'p.json')!r}]); "
            "print('torch' in sys.modules, 'planners.diffusion.sample' in sys.modules); sys.exit(c)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path)
    refused(p.returncode, p.stderr, "--checkpoint", "nope.pt", "no such file")
    assert p.stdout.split() == ["False", "False"]  # neither the model nor torch was loaded
    only(tmp_path, "s.json")


def test_a_fifo_as_an_input_is_refused_without_opening_it(tmp_path, write_json):
    scn = write_json(scenario_dict(), "s.json")
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    for argv in (["check", fifo, scn], ["check", scn, fifo], ["bench", fifo, "-o", "b"],
                 ["plan", fifo, "--method", "straight", "-o", "p.json"]):
        # a command that opened it would wait for a writer: the timeout fails the test
        p = subprocess.run([sys.executable, "-m", "pdmsim", *map(str, argv)], capture_output=True,
                           text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)},
                           cwd=tmp_path)
        refused(p.returncode, p.stderr, "pipe.json", "FIFO")
    only(tmp_path, "s.json", "pipe.json")


def test_a_trailing_slash_names_a_folder_that_does_not_exist(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan = straight_plan(tmp_path, capsys, scn)
    for argv in (["generate", "circle-swap", "-o", f"{tmp_path / 'g.json'}/"],
                 ["plan", scn, "--method", "straight", "-o", f"{tmp_path / 'q.json'}/"],
                 ["project", scn, plan, "-o", f"{tmp_path / 'r.json'}/"],
                 ["plot", scn, plan, "-o", f"{tmp_path / 'f.png'}/"]):
        code, _, err = run(capsys, *argv)
        refused(code, err, "names a folder")
    only(tmp_path, "s.json", "p.json")


def test_a_foreign_rows_file_nested_deep_is_bad_input(tmp_path, capsys, write_json):
    from test_bench import tiny_suite

    out = tmp_path / "out"
    out.mkdir()
    (out / "rows.jsonl").write_text("[" * 100_000 + "]" * 100_000 + "\n")
    code, _, err = run(capsys, "bench", tiny_suite(tmp_path), "--methods", "straight",
                       "--workers", "1", "-o", out)
    refused(code, err, "rows.jsonl", "line 1", "nested too deeply")
    assert sorted(p.name for p in out.iterdir()) == ["rows.jsonl"]


def _slow_command(script_body: str, argv: list[str], tmp_path: Path, sig: int):
    """Run ``pdmsim argv`` in a child whose planner or solver is made to wait after printing
    'ready', signal it there, and return (exit status, stderr)."""
    # a job started in the background inherits SIGINT ignored: give the child Ctrl-C back
    script = ("import signal, sys, time\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n"
              + script_body +
              f"\nfrom pdmsim.cli import main\nsys.exit(main({[str(a) for a in argv]!r}))\n")
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path)
    try:
        assert p.stdout.readline().strip() == "ready"
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    return p.returncode, err


# A solver that swallows the interrupt, as CasADi's IPOPT interface does.
SWALLOWING_SOLVER = swallowing_patch("planners.projection.api", "project",
                                     also=("planners.projection",))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_a_solver_swallows_still_stops_the_command(sig, tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan = straight_plan(tmp_path, capsys, scn)
    code, err = _slow_command(SWALLOWING_SOLVER, ["project", scn, plan, "-o", "r.json"], tmp_path, sig)
    assert code == 128 + sig and len(err.strip().splitlines()) == 1 and "nothing written" in err, err
    only(tmp_path, "s.json", "p.json")


# The real IPOPT through CasADi, which turns the interrupt into a stopped solve and returns:
# 'ready' is printed as the solve starts, on a projection that takes it many iterations.
REAL_IPOPT = """
import casadi
real = casadi.nlpsol
class Announced:
    def __init__(self, solver):
        self.solver = solver
    def __call__(self, **kw):
        print('ready', flush=True)
        return self.solver(**kw)
    def __getattr__(self, name):
        return getattr(self.solver, name)
casadi.nlpsol = lambda *args, **kwargs: Announced(real(*args, **kwargs))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ipopt_stops_on_a_signal_and_writes_nothing(sig, tmp_path, capsys):
    scn = tmp_path / "ad.json"
    assert run(capsys, "generate", "agent-dense", "--agents", "16", "--seed", "2", "-o", scn)[0] == 0
    plan = straight_plan(tmp_path, capsys, scn)
    code, err = _slow_command(REAL_IPOPT, ["project", scn, plan, "--method", "ipopt", "-o", "r.json"],
                              tmp_path, sig)
    assert code == 128 + sig and "nothing written" in err and "Traceback" not in err, err
    only(tmp_path, "ad.json", "p.json")


SLOW_STRAIGHT = """
import dataclasses
import planners.registry as registry
entry = registry.entry('straight')
def slow(scn, seed, **options):
    print('ready', flush=True)
    time.sleep(60)
registry._TABLE['straight'] = dataclasses.replace(entry, run=slow)
"""


def test_bench_exits_143_on_sigterm_and_130_on_ctrl_c(tmp_path):
    from test_bench import tiny_suite

    suite = tiny_suite(tmp_path)
    for sig in (signal.SIGTERM, signal.SIGINT):
        code, err = _slow_command(SLOW_STRAIGHT, ["bench", suite, "--methods", "straight", "--workers",
                                                  "1", "--no-progress", "-o", f"out{sig}"], tmp_path, sig)
        assert code == 128 + sig, err
        assert "Traceback" not in err


def test_an_interrupted_train_leaves_an_existing_output_alone(tmp_path, capsys, monkeypatch):
    from pdmsim.dataset import build_dataset
    from planners.diffusion.checkpoint import read_checkpoint
    import planners.diffusion.train as train

    data = tmp_path / "cs.npz"
    build_dataset("circle-swap", 3, data, n_agents=2, workers=1, progress=False)
    out = tmp_path / "model.pt"
    out.write_bytes(b"the user's earlier model")
    real, calls = train.train_step, []

    def step_then_interrupt(*args, **kwargs):  # Ctrl-C during the fourth step
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train, "train_step", step_then_interrupt)
    code, stdout, err = run(capsys, "train", data, "-o", out, "--steps", "10", "--save-every", "2",
                            "--eval-every", "100", "--channels", "8,8,16", "--no-progress")
    assert code == 130
    assert out.read_bytes() == b"the user's earlier model"
    partial = tmp_path / "model.partial.pt"
    assert read_checkpoint(partial)["meta"]["steps"] == 3
    assert json.loads(stdout)["checkpoint"] == str(partial)
    assert str(partial) in err.strip().splitlines()[-1] and "not touched" in err
    only(tmp_path, "cs.npz", "model.pt", "model.partial.pt")
    # resumed from there, a finished run replaces -o and removes its own resume points
    # (model.partial.1.pt, as model.partial.pt was taken); the one it resumed from stays
    monkeypatch.setattr(train, "train_step", real)
    code, _, err = run(capsys, "train", data, "-o", out, "--resume", partial, "--steps", "5",
                       "--save-every", "2", "--no-progress")
    assert code == 0 and read_checkpoint(out)["meta"]["steps"] == 5
    assert err.strip().splitlines()[-1].startswith(f"pdmsim train: wrote {out} ")  # says where
    only(tmp_path, "cs.npz", "model.pt", "model.partial.pt")


def test_progress_is_drawn_only_on_a_terminal_or_when_asked(tmp_path, capsys, write_json, monkeypatch):
    scn = write_json(scenario_dict(), "s.json")
    plan = straight_plan(tmp_path, capsys, scn)
    argv = ["project", scn, plan, "-o", tmp_path / "r.json"]
    _, out, err = run(capsys, *argv)  # stderr is not a terminal here: no bar
    assert "elapsed" not in err and "wrote" in out
    monkeypatch.setenv("PDMSIM_PROGRESS", "1")
    _, out, err = run(capsys, *argv)
    assert "project (" in err and "elapsed" in err and "elapsed" not in out
    _, _, err = run(capsys, *argv, "--no-progress")
    assert "elapsed" not in err


# The straight line behind a solver that swallows the interrupt (as CasADi's IPOPT does), on
# its first call: 'ready' inside the try, so a signal sent on reading it is always swallowed.
SWALLOWING_STRAIGHT = """
import dataclasses
import planners.registry as registry
entry = registry.entry('straight')
calls = []
def swallowing(scn, seed, **options):
    calls.append(1)
    if len(calls) == 1:
        try:
            print('ready', flush=True)
            time.sleep(60)
        except KeyboardInterrupt:
            pass
    return entry.run(scn, seed, **options)
registry._TABLE['straight'] = dataclasses.replace(entry, run=swallowing)
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_bench_stops_at_a_signal_its_solver_swallowed_and_keeps_no_row_it_cut(sig, tmp_path):
    # With one worker the plans run in the command's own process, where the solver eats the
    # signal: the run must still stop, and the cut solve's row must not be kept (a rerun redoes it).
    from pdmsim.bench.runner import read_rows
    from test_bench import tiny_suite

    suite = tiny_suite(tmp_path)
    code, err = _slow_command(SWALLOWING_STRAIGHT, ["bench", suite, "--methods", "straight",
                                                    "--workers", "1", "--no-progress", "-o", "out"],
                              tmp_path, sig)
    assert code == 128 + sig and "Traceback" not in err, err
    assert read_rows(tmp_path / "out" / "rows.jsonl") == []


# A caller of the ProxQP guard, its guard and standby ready, waiting for Ctrl-C.
GUARDED_CALLER = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)
from planners.projection.qp import _Worker
_Worker.ensure()
try:
    print('ready', flush=True)
    time.sleep(60)
except KeyboardInterrupt:
    print('stopped', flush=True)
"""


def test_a_ctrl_c_at_the_terminal_leaves_the_proxqp_guard_quiet():
    # The terminal sends Ctrl-C to the whole foreground process group: the guard process
    # (and its standby) died of it with a KeyboardInterrupt traceback beside the command's line.
    p = subprocess.Popen([sys.executable, "-c", GUARDED_CALLER], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT)
    try:
        assert p.stdout.readline().strip() == "ready"
        os.killpg(p.pid, signal.SIGINT)  # the caller's group, as a terminal does
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert out.strip() == "stopped" and "Traceback" not in err, err
