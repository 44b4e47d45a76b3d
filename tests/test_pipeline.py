"""End to end: the demo and `pdmsim simulate` through the command, with real MuJoCo and GL."""
import json
import os

import imageio.v3 as iio
import numpy as np
import pytest

from pdmsim.cli import main
from pdmsim.gl import gl_backend, require_gl
from conftest import scenario_dict


def _gl_or_skip():
    """Skip only where this machine has no OpenGL backend at all (no EGL, OSMesa or display);
    where one is there, a context that fails to render is a failure of the test."""
    backend = gl_backend()
    headless = backend == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if backend is None or headless:
        pytest.skip(f"GL is unavailable on this machine (backend {backend!r}"
                    f"{', no display' if headless else ''}), so nothing can be rendered")
    require_gl()  # a backend is there: a context that fails is a failure


def test_demo_plans_checks_simulates_and_renders(tmp_path, capsys):
    _gl_or_skip()
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--size", "320x240"]) == 0
    printed = capsys.readouterr().out
    for name in ("scenario.json", "plan.json", "check.json", "simulate.json", "plan.png", "run.mp4"):
        assert (out / name).exists() and str(out / name) in printed
    assert json.loads((out / "check.json").read_text())["feasible"] is True
    sim = json.loads((out / "simulate.json").read_text())
    assert sim["contacts"] == 0 and sim["goals_reached"] == 4
    frames = iio.imread(out / "run.mp4")
    assert frames.shape[1:] == (240, 320, 3) and frames.std() > 10
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.5  # agents moved


def test_simulate_command_counts_contacts_and_writes_gif(tmp_path, capsys, write_json):
    _gl_or_skip()
    scn = write_json(scenario_dict(), "s.json")
    plan = tmp_path / "p.json"
    assert main(["plan", str(scn), "--method", "straight", "-o", str(plan)]) == 1
    capsys.readouterr()
    gif = tmp_path / "run.gif"
    code = main(["simulate", str(scn), str(plan), "--json", "--video", str(gif)])
    sim = json.loads(capsys.readouterr().out)
    assert code == 1 and sim["contacts"] >= 1            # the head-on swap must touch
    assert any(p["kind"] == "agent_agent" for p in sim["pairs"])
    assert set(sim) >= {"contacts", "contact_steps", "pairs", "min_clearance", "max_tracking_error",
                        "goals_reached", "sim_time_s"}
    assert iio.imread(gif).shape[0] > 10


def test_simulate_bad_video_name_is_exit_2(tmp_path, capsys, write_json):
    scn = write_json(scenario_dict(), "s.json")
    plan = tmp_path / "p.json"
    main(["plan", str(scn), "--method", "straight", "-o", str(plan)])
    capsys.readouterr()
    assert main(["simulate", str(scn), str(plan), "--video", str(tmp_path / "v.avi")]) == 2
    assert "v.avi" in capsys.readouterr().err and not (tmp_path / "v.avi").exists()
