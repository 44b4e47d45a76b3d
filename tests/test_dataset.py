"""The dataset builder: file round trip, smoothing, mixed builds, determinism across worker
counts, and a command that cannot destroy data (bad input, interrupts, empty builds)."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from conftest import swallowing_patch
from pdmsim.cli import main
from pdmsim.constraints import check, path_length
from pdmsim.dataset import (Spec, _write_new, build_dataset, instance_seed, load_dataset,
                            parse_spec, partial_path, write_npz)
from pdmsim.errors import InputError
from pdmsim.generators import generate
from pdmsim.margins import resolve_margins
from planners.classical.prioritized import plan_prioritized

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "od.npz"
    summary = build_dataset("obstacle-dense", 5, out, seed=11, workers=1, progress=False)
    return out, summary


def test_round_trip_matches_the_generator_and_the_smoothed_plans_pass_check(small):
    out, summary = small
    data = load_dataset(out)
    assert summary["attempted"] == 5 and summary["solved"] == len(data) >= 4
    assert summary["file"] == str(out) and not summary["partial"]
    assert sorted(p.name for p in out.parent.iterdir()) == ["od.npz"]  # no summary beside it
    assert [d.index for d in data] == sorted(d.index for d in data)
    for d in data:
        assert d.seed == instance_seed(11, d.index)
        scn = generate("obstacle-dense", seed=d.seed)
        for field in ("starts", "goals", "radii", "vmax", "obstacle_centers", "obstacle_radii", "workspace"):
            np.testing.assert_array_equal(getattr(d.scenario, field), getattr(scn, field))
        assert (d.scenario.horizon, d.scenario.dt) == (scn.horizon, scn.dt)
        assert d.trajectories.shape == (scn.n_agents, scn.horizon, 2)
        assert check(scn, d.trajectories, margins=resolve_margins(scn)).feasible
        assert d.stats["time_s"] > 0 and "expanded" in d.stats
        raw = plan_prioritized(scn, seed=d.seed).trajectories
        assert d.length_before == pytest.approx(path_length(raw))
        assert d.length_after == pytest.approx(path_length(d.trajectories))
        assert d.length_after <= d.length_before
        assert d.smoothed == (not np.array_equal(raw, d.trajectories))
    sm = summary["smoothing"]
    assert sm["on"] and sm["smoothed"] == sum(d.smoothed for d in data) >= 1
    assert sm["length_after_m"] < sm["length_before_m"]
    assert sm["length_before_m"] == pytest.approx(sum(d.length_before for d in data), abs=1e-3)


def test_no_smooth_keeps_the_planner_plans(tmp_path):
    out = tmp_path / "raw.npz"
    s = build_dataset("narrow-corridor", 2, out, seed=5, workers=1, smooth=False, progress=False)
    assert not s["smoothing"]["on"] and s["smoothing"]["smoothed"] == 0
    for d in load_dataset(out):
        np.testing.assert_array_equal(d.trajectories, plan_prioritized(d.scenario, seed=d.seed).trajectories)
        assert not d.smoothed and d.length_before == d.length_after
    assert int(np.load(out)["smooth_passes"]) == 0


def test_mixed_build_spans_families_and_counts_in_one_padded_file(tmp_path):
    out = tmp_path / "mixed.npz"
    specs = ["circle-swap:2", "agent-dense:6:0", "narrow-corridor:4"]
    s = build_dataset(specs, 2, out, seed=7, workers=1, progress=False)
    z = np.load(out)
    assert str(z["family"]) == "mixed" and z["trajectories"].shape[1] == 6
    data = load_dataset(out)
    assert len(data) == s["solved"] == 6
    assert [d.index for d in data] == list(range(6))
    assert [d.spec for d in data] == ["circle-swap:2"] * 2 + ["agent-dense:6:0"] * 2 + ["narrow-corridor:4"] * 2
    assert [d.scenario.n_agents for d in data] == [2, 2, 6, 6, 4, 4]
    assert [d.scenario.n_obstacles for d in data][2:4] == [0, 0]
    for d in data:
        assert d.seed == instance_seed(7, d.index)
        assert check(d.scenario, d.trajectories).feasible
    assert [p["spec"] for p in s["specs"]] == specs and all(p["solved"] == 2 for p in s["specs"])


def test_specs_parse_and_print():
    assert parse_spec("obstacle-dense") == Spec("obstacle-dense")
    assert parse_spec("agent-dense:32") == Spec("agent-dense", 32)
    assert parse_spec("agent-dense::0") == Spec("agent-dense", None, 0)
    assert str(Spec("agent-dense", None, 0)) == "agent-dense::0"
    assert str(Spec("obstacle-dense", 8, 30)) == "obstacle-dense:8:30"
    for bad in ("nope:4", "obstacle-dense:x", "obstacle-dense:1:2:3"):
        with pytest.raises(InputError, match="spec"):
            parse_spec(bad)


def test_padding_for_different_agent_and_obstacle_counts(tmp_path):
    kept = []
    for k, (n, m) in enumerate([(2, 0), (5, 3)]):
        scn = generate("circle-swap", seed=k, n_agents=n, n_obstacles=m)
        res = plan_prioritized(scn, seed=k)
        assert res.solved
        kept.append({"index": k, "seed": k, "scenario": scn, "trajectories": res.trajectories,
                     "stats": res.stats})
    out = tmp_path / "mixed.npz"
    write_npz(out, "circle-swap", 0, kept)
    z = np.load(out)
    assert z["trajectories"].shape == (2, 5, 64, 2) and list(z["n_agents"]) == [2, 5]
    assert z["obstacle_radii"].shape == (2, 3) and np.isnan(z["obstacle_radii"][0]).all()
    assert np.isnan(z["trajectories"][0, 2:]).all()
    back = load_dataset(out)
    for r, d in zip(kept, back):
        np.testing.assert_array_equal(d.trajectories, r["trajectories"])
        np.testing.assert_array_equal(d.scenario.obstacle_centers, r["scenario"].obstacle_centers)
        assert d.scenario.name == r["scenario"].name
        assert check(d.scenario, d.trajectories).feasible


def test_files_without_the_new_keys_still_load(small, tmp_path):
    out, _ = small
    new = dict(np.load(out))
    old = {k: v for k, v in new.items()
           if k not in ("families", "specs", "length_before", "length_after", "smoothed", "smooth_passes")}
    np.savez_compressed(tmp_path / "old.npz", **old)
    a, b = load_dataset(out), load_dataset(tmp_path / "old.npz")
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.trajectories, y.trajectories)
        assert y.scenario.family == "obstacle-dense" and not y.smoothed
        assert y.length_before == y.length_after == pytest.approx(x.length_after)


def test_same_seed_same_data_whatever_the_worker_count(small, tmp_path):
    out, _ = small
    out2 = tmp_path / "od2.npz"
    build_dataset("obstacle-dense", 5, out2, seed=11, workers=2, progress=False)
    a, b = np.load(out), np.load(out2)
    for key in ("index", "seed", "trajectories", "starts", "goals", "obstacle_centers", "length_before"):
        np.testing.assert_array_equal(a[key], b[key])
    out3 = tmp_path / "od3.npz"
    build_dataset("obstacle-dense", 2, out3, seed=12, workers=1, progress=False)
    assert not np.array_equal(np.load(out3)["seed"], a["seed"][:2])


def test_bad_arguments_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="family"):
        build_dataset("no-such-family", 1, tmp_path / "x.npz", progress=False)
    with pytest.raises(InputError, match="count"):
        build_dataset("obstacle-dense", 0, tmp_path / "x.npz", progress=False)
    with pytest.raises(InputError, match="workers"):
        build_dataset("obstacle-dense", 1, tmp_path / "x.npz", workers=0, progress=False)
    assert not list(tmp_path.iterdir())
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz: not a readable npz"):
        load_dataset(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(InputError, match="other.npz: format"):
        load_dataset(tmp_path / "other.npz")


# ------------------------------------------------------------------ the command

def _existing(tmp_path) -> tuple[Path, bytes]:
    """A user's file d.npz already there, whose bytes must survive."""
    p = tmp_path / "d.npz"
    p.write_bytes(b"the user's complete dataset")
    return p, p.read_bytes()


def _refused(capsys, argv, tmp_path, before) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before)
    return err


@pytest.mark.parametrize("args,says", [
    (["obstacle-dense", "--agents", "0"], "spec obstacle-dense:0: agents: must be"),
    (["obstacle-dense:99"], "between 1 and 16"),
    (["narrow-corridor:3"], "even"),
    (["circle-swap", "--obstacles", "11"], ": obstacles: must be"),
    (["no-such-family"], "spec"),
    (["obstacle-dense:4", "obstacle-dense", "--agents", "4"], "twice"),
    (["obstacle-dense", "--seed", "-1"], "--seed"),
    (["obstacle-dense", "--seed", str(2**63)], "--seed"),
    (["obstacle-dense", "--time-limit", "inf"], "3600"),
    (["obstacle-dense", "--time-limit", "nan"], "--time-limit"),
    (["obstacle-dense", "--time-limit", "0"], "--time-limit"),
    (["obstacle-dense", "--count", "100000000"], "1000000"),
    (["obstacle-dense", "--count", "0"], "--count"),
    (["obstacle-dense", "--workers", "0"], "--workers"),
    (["obstacle-dense", "--workers", "100000"], "256"),
])
def test_bad_input_is_one_line_exit_2_and_touches_nothing(capsys, tmp_path, args, says):
    out, data = _existing(tmp_path)
    argv = ["dataset", *args, "-o", str(out)]
    if "--count" not in args:
        argv += ["--count", "2"]
    assert says in _refused(capsys, argv, tmp_path, ["d.npz"])
    assert out.read_bytes() == data


def test_outputs_that_are_not_regular_files_or_not_npz_are_refused(capsys, tmp_path):
    target = tmp_path / "real.npz"
    target.write_bytes(b"x")
    (tmp_path / "link.npz").symlink_to(target)
    (tmp_path / "dir.npz").mkdir()
    os.mkfifo(tmp_path / "fifo.npz")
    names = ["real.npz", "link.npz", "dir.npz", "fifo.npz"]
    for name, says in (("link.npz", "symlink"), ("dir.npz", "directory"), ("fifo.npz", "not a regular")):
        err = _refused(capsys, ["dataset", "obstacle-dense", "--count", "1", "-o", str(tmp_path / name)],
                       tmp_path, names)
        assert name in err and says in err
    assert "expected a .npz" in _refused(
        capsys, ["dataset", "obstacle-dense", "--count", "1", "-o", str(tmp_path / "x.json")], tmp_path, names)
    assert target.read_bytes() == b"x"


def test_summary_goes_to_stdout_and_to_a_file_only_when_named(capsys, tmp_path):
    out = tmp_path / "d.npz"
    (tmp_path / "d.json").write_text("user's notes")  # the old summary name: never touched
    summ = tmp_path / "s.json"
    summ.write_text("user's file")
    base = ["dataset", "circle-swap:2", "--count", "1", "--workers", "1", "-o", str(out)]
    assert "--force" in _refused(capsys, base + ["--summary", str(summ)], tmp_path, ["d.json", "s.json"])
    assert "same file" in _refused(capsys, base + ["--summary", str(out)], tmp_path, ["d.json", "s.json"])
    assert main(base) == 0
    cap = capsys.readouterr()
    printed = json.loads(cap.out)
    assert printed["solved"] == 1 and printed["file"] == str(out)
    assert "wrote" in cap.err and "smoothed" in cap.err
    assert summ.read_text() == "user's file" and (tmp_path / "d.json").read_text() == "user's notes"
    assert main(base + ["--summary", str(summ), "--force"]) == 0
    assert json.loads(summ.read_text())["solved"] == 1
    capsys.readouterr()


def test_a_build_that_solves_nothing_exits_1_and_writes_nothing(capsys, tmp_path):
    out, data = _existing(tmp_path)
    argv = ["dataset", "obstacle-dense", "--count", "2", "--workers", "1", "--time-limit", "1e-9",
            "-o", str(out)]
    assert main(argv) == 1
    cap = capsys.readouterr()
    assert json.loads(cap.out)["solved"] == 0 and json.loads(cap.out)["file"] is None
    assert "nothing written" in cap.err.strip().splitlines()[-1]
    assert out.read_bytes() == data and sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]


def test_partial_files_never_replace_a_file(tmp_path, small):
    src, _ = small
    kept = [{"index": d.index, "seed": d.seed, "scenario": d.scenario, "trajectories": d.trajectories,
             "stats": d.stats} for d in load_dataset(src)]
    out = tmp_path / "d.npz"
    first = partial_path(out)
    assert first.name == "d.partial.npz"
    first.write_bytes(b"older partial")
    written = _write_new(first, "obstacle-dense", 11, kept, 4)
    assert written.name == "d.partial.1.npz" and first.read_bytes() == b"older partial"
    assert len(load_dataset(written)) == len(kept)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.partial.1.npz", "d.partial.npz"]


def _dataset_child(argv: list[str], preamble: str = "") -> subprocess.Popen:
    """``pdmsim dataset argv`` in a child process, its bar on stderr (a pipe) as well."""
    # A shell that starts the suite in the background leaves SIGINT ignored in its children,
    # and Python keeps an ignored SIGINT: the child restores Ctrl-C's default handler.
    code = ("import signal, sys, time\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n"
            + preamble + f"\nfrom pdmsim.cli import main\nsys.exit(main({['dataset', *argv]!r}))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PDMSIM_PROGRESS": "1"}
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, cwd=ROOT)


class _Bar:
    """Reads a child's stderr as it comes (tqdm redraws its line with \\r, so bytes, not
    lines) and says when its bar has counted ``n`` instances: the trigger of a signal."""

    def __init__(self, proc: subprocess.Popen, total: int):
        self.buf, self.total, self.cond = bytearray(), total, threading.Condition()
        self.proc, self.eof = proc, False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        while chunk := self.proc.stderr.read1(256):
            with self.cond:
                self.buf.extend(chunk)
                self.cond.notify_all()
        with self.cond:  # the child ended: wake the waiter
            self.eof = True
            self.cond.notify_all()

    def counted(self) -> int:
        counts = re.findall(rb"(\d+)/%d" % self.total, bytes(self.buf))
        return int(counts[-1]) if counts else 0

    def wait_for(self, n: int) -> None:
        """Until the bar shows ``n`` or the child ends (a guard of 10 min against a hang only:
        the trigger is the count, whatever the machine's load)."""
        with self.cond:
            self.cond.wait_for(lambda: self.counted() >= n or self.eof, timeout=600)
        assert self.counted() >= n, bytes(self.buf)[-500:]

    def text(self) -> str:
        self.thread.join(timeout=600)
        assert not self.thread.is_alive()
        return bytes(self.buf).decode()


def _interrupted(proc: subprocess.Popen, bar: _Bar, sig: int) -> tuple[dict, str]:
    """Send ``sig`` to the child; (its summary, its stderr) once it has ended with 128 + sig."""
    try:
        proc.send_signal(sig)
        stdout = proc.stdout.read()
        assert proc.wait(timeout=600) == 128 + sig, bytes(bar.buf)[-500:]  # 130 Ctrl-C, 143 SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = bar.text()
    last = err.strip().splitlines()[-1]
    assert "interrupted" in last and "d.partial.npz" in last and "not touched" in last, err[-500:]
    assert "Traceback" not in err, err
    return json.loads(stdout), err


@pytest.mark.parametrize("sig,workers", [(signal.SIGINT, 1), (signal.SIGTERM, 2)])
def test_an_interrupted_build_leaves_the_existing_file_and_saves_a_partial_one(tmp_path, sig, workers):
    out, data = _existing(tmp_path)
    proc = _dataset_child(["obstacle-dense", "--count", "400", "--seed", "3", "--workers",
                           str(workers), "-o", str(out)])
    bar = _Bar(proc, 400)
    try:
        bar.wait_for(3)
    except BaseException:
        proc.kill()
        raise
    summary, _ = _interrupted(proc, bar, sig)
    assert out.read_bytes() == data
    assert summary["interrupted"] is True and summary["partial"] is True
    assert 3 <= summary["attempted"] < 400
    partial = tmp_path / "d.partial.npz"
    assert summary["file"] == str(partial)
    data_back = load_dataset(partial)
    assert len(data_back) == summary["solved"] >= 1
    for d in data_back:
        scn = generate("obstacle-dense", seed=instance_seed(3, d.index))
        assert check(scn, d.trajectories).feasible
    # No temporary files are left beside them.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz", "d.partial.npz"]


# A planner that swallows the interrupt, as CasADi's IPOPT interface does: on its third call
# it says 'ready' and waits.
SWALLOWING_PLANNER = swallowing_patch("planners.classical.prioritized", "plan_prioritized",
                                      on_call=3, sleep_s=120)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_a_solve_that_swallows_it_still_stops_the_build(tmp_path, sig):
    # Even with one worker a solver that eats the signal must not let the build go on and
    # replace the user's file: the solving runs in a worker process, the command only waits.
    out, data = _existing(tmp_path)
    proc = _dataset_child(["obstacle-dense:2:4", "--count", "5", "--seed", "1", "--workers", "1",
                           "-o", str(out)], SWALLOWING_PLANNER)
    bar = _Bar(proc, 5)
    try:
        assert proc.stdout.readline().strip() == b"ready"  # the third instance is being solved
        bar.wait_for(2)  # and the command has taken the first two
    except BaseException:
        proc.kill()
        raise
    summary, _ = _interrupted(proc, bar, sig)
    assert out.read_bytes() == data
    assert summary["interrupted"] is True and summary["attempted"] == 2
    assert [d.index for d in load_dataset(tmp_path / "d.partial.npz")] == [0, 1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz", "d.partial.npz"]
