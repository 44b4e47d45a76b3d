"""The dataset builder: file round trip, determinism across worker counts, Ctrl-C keeps work."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pdmsim.constraints import check
from pdmsim.dataset import build_dataset, instance_seed, load_dataset, summary_path, write_npz
from pdmsim.errors import InputError
from pdmsim.generators import generate

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "od.npz"
    summary = build_dataset("obstacle-dense", 5, out, seed=11, workers=1, progress=False)
    return out, summary


def test_round_trip_matches_the_generator_and_passes_check(small):
    out, summary = small
    data = load_dataset(out)
    assert summary["attempted"] == 5 and summary["solved"] == len(data) >= 4
    assert json.loads(summary_path(out).read_text()) == summary
    assert [d.index for d in data] == sorted(d.index for d in data)
    for d in data:
        assert d.seed == instance_seed(11, d.index)
        scn = generate("obstacle-dense", seed=d.seed)
        for field in ("starts", "goals", "radii", "vmax", "obstacle_centers", "obstacle_radii", "workspace"):
            np.testing.assert_array_equal(getattr(d.scenario, field), getattr(scn, field))
        assert (d.scenario.horizon, d.scenario.dt) == (scn.horizon, scn.dt)
        assert d.trajectories.shape == (scn.n_agents, scn.horizon, 2)
        assert check(scn, d.trajectories).feasible
        assert d.stats["time_s"] > 0 and "expanded" in d.stats


def test_padding_for_different_agent_and_obstacle_counts(tmp_path):
    from planners.classical.prioritized import plan_prioritized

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


def test_same_seed_same_data_whatever_the_worker_count(small, tmp_path):
    out, _ = small
    out2 = tmp_path / "od2.npz"
    build_dataset("obstacle-dense", 5, out2, seed=11, workers=2, progress=False)
    a, b = np.load(out), np.load(out2)
    for key in ("index", "seed", "trajectories", "starts", "goals", "obstacle_centers"):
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


def test_ctrl_c_leaves_a_readable_partial_file(tmp_path):
    out = tmp_path / "partial.npz"
    code = ("from pdmsim.dataset import build_dataset; "
            f"build_dataset('obstacle-dense', 400, {str(out)!r}, seed=3, workers=2)")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, env=env, cwd=ROOT)
    buf = bytearray()

    def read_stderr():  # tqdm redraws its line with \r, so read bytes, not lines
        while chunk := proc.stderr.read1(256):
            buf.extend(chunk)

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        done = 0
        while done < 3 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            counts = re.findall(rb"(\d+)/400", bytes(buf))
            done = int(counts[-1]) if counts else 0
        assert done >= 3, bytes(buf)[-500:]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, bytes(buf)[-500:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=5)
    summary = json.loads(summary_path(out).read_text())
    assert summary["interrupted"] is True
    assert 3 <= summary["attempted"] < 400
    data = load_dataset(out)
    assert len(data) == summary["solved"] >= 1
    for d in data:
        scn = generate("obstacle-dense", seed=instance_seed(3, d.index))
        assert check(scn, d.trajectories).feasible
    # No temporary files are left beside it.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["partial.json", "partial.npz"]
