"""A time limit is a hard stop of the whole call: past it no further network call, descent
step, projection or planner runs, and the call returns its documented fallback.

Untimed: the samplers' clock stands still but for a fixed step ``UNIT`` at each network call
(``time.perf_counter`` patched in the modules that read it), so where the stop falls is a
count; it starts at the real clock and its step is so long that a projection, which reads
the real clock, never meets the stop between two steps. A stop already past is a deadline
before now.
"""
import os
import subprocess
import sys
import time
import types
from dataclasses import replace

import numpy as np
import pytest
import torch

import planners.diffusion.sample as sample
import planners.diffusion.steps as steps
import planners.stop as stop
from pdmsim.cli import main
from pdmsim.generators import generate
from pdmsim.plan import load_plan
from pdmsim.scenario import save_scenario
from planners.diffusion.denoiser import Denoiser, ModelConfig
from planners.diffusion.sample import SamplerOptions, plan_diffusion
from planners.diffusion.score_net import NetConfig
from planners.registry import plan

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
UNIT = 1000.0  # [s] the clock's step at each network call
TINY = ModelConfig(net=NetConfig(channels=(16, 16, 16), emb=16, heads=2, groups=4))
# 6 levels of one step, the last 2 projected: network calls 1-4 unprojected, 5 and 6 each
# followed by a projection, call 7 the final denoising and its projection
LOOP = SamplerOptions(levels=6, steps_per_level=1, projected_levels=2, time_limit=600.0)


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return Denoiser(TINY).eval()


class Clock:
    """A ``time`` module whose ``perf_counter`` stands still until ``tick`` moves it on."""

    def __init__(self):
        self.start = self.now = time.perf_counter()

    def perf_counter(self) -> float:
        return self.now

    def tick(self, units: float = 1.0) -> None:
        self.now += units * UNIT

    def limit(self, units: float) -> float:
        """A time limit [s] that ends ``units`` steps after the clock's start (from now)."""
        return self.start + units * UNIT - self.now


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    fake = types.SimpleNamespace(perf_counter=c.perf_counter)
    for mod in (sample, steps, stop):
        monkeypatch.setattr(mod, "time", fake)
    return c


class Ticking(torch.nn.Module):
    """The model, with the clock moved one step at each call; calls counted."""

    def __init__(self, model, clock):
        super().__init__()
        self.model, self.clock, self.calls = model, clock, 0
        self.horizon, self.sigma_max, self.sigma_min = model.horizon, model.sigma_max, model.sigma_min

    def forward(self, *args):
        self.calls += 1
        self.clock.tick()
        return self.model(*args)


@pytest.fixture
def counted(monkeypatch):
    """Calls of the work that must not run past a stop: projections, repairs, final checks."""
    n = {"project": 0, "repair": 0, "checks": 0}

    def counting(name, fn):
        def run(*a, **k):
            n[name] += 1
            return fn(*a, **k)
        return run

    monkeypatch.setattr(steps, "project", counting("project", steps.project))
    monkeypatch.setattr(steps, "repair", counting("repair", steps.repair))
    monkeypatch.setattr(sample, "check_with_margins", counting("checks", sample.check_with_margins))
    return n


def scenario():
    return generate("circle-swap", seed=910_041, n_agents=4)


def test_no_limit_hit_the_clock_changes_nothing(tiny_model, clock, counted):
    scn = scenario()
    free = plan_diffusion("pdm", scn, seed=1, options=LOOP, model=tiny_model)
    ticking = Ticking(tiny_model, clock)
    timed = plan_diffusion("pdm", scn, seed=1, options=replace(LOOP, time_limit=clock.limit(8)), model=ticking)
    assert ticking.calls == 7 and not timed.info.get("timed_out")
    np.testing.assert_array_equal(free.trajectories, timed.trajectories)


@pytest.mark.parametrize("method", ["dm", "gdm"])
def test_dm_and_gdm_stop_at_the_first_network_call_past_the_stop(method, tiny_model, clock, counted,
                                                                   monkeypatch):
    # a limit of 3 steps less 0.5 kept for (1 sample + 1) checks: the stop at 2.5 steps, so 2
    # network calls, the third (which would end at 3 steps, as long as the last) not begun;
    # no finished sample, no plan
    monkeypatch.setattr(stop, "check_seconds", lambda scn: 0.25 * UNIT)
    ticking = Ticking(tiny_model, clock)
    out = plan_diffusion(method, scenario(), seed=0, options=replace(LOOP, time_limit=clock.limit(3.0)),
                         model=ticking)
    assert ticking.calls == 2 and out.info["network_calls"] == 2
    assert out.trajectories is None and out.info["timed_out"]
    assert "after 2 of 7 network calls" in out.info["reason"]
    assert counted["checks"] == 0


def test_gdm_stops_its_descent_at_the_stop(tiny_model, clock, monkeypatch):
    # every descent step moves the clock 0.125 steps: the final 20 are cut where the stop falls
    monkeypatch.setattr(stop, "check_seconds", lambda scn: 0.0)
    grads = []
    real = sample.Penalty.gradient

    def gradient(self, x):
        grads.append(1)
        clock.tick(0.125)
        return real(self, x)

    monkeypatch.setattr(sample.Penalty, "gradient", gradient)
    ticking = Ticking(tiny_model, clock)
    opt = replace(LOOP, time_limit=clock.limit(7 + 6 * 2 * 0.125 + 0.7), guidance_steps=2, guidance_final_steps=20)
    out = plan_diffusion("gdm", scenario(), seed=0, options=opt, model=ticking)
    # 7 network calls, 6 levels x 2 descent steps, then 6 of the final 20 (0.75 steps > 0.7)
    assert ticking.calls == 7 and len(grads) == 6 * 2 + 6
    assert out.trajectories is None and out.info["timed_out"]


def test_pdm_stopped_before_its_first_projection_projects_nothing(tiny_model, clock, counted):
    ticking = Ticking(tiny_model, clock)
    out = plan_diffusion("pdm", scenario(), seed=0, options=replace(LOOP, time_limit=clock.limit(2.5)),
                         model=ticking)
    # the stop at 2.5 steps: calls 1 and 2, the third (ending at 3) not begun, no projection
    # nor check ran
    assert ticking.calls == 2 and out.info["network_calls"] == 2
    assert out.trajectories is None and out.info["timed_out"]
    assert "before the first projection" in out.info["reason"]
    assert counted == {"project": 0, "repair": 0, "checks": 0}


def test_pdm_stopped_after_a_projection_keeps_it_and_makes_no_further_call(tiny_model, clock, counted,
                                                                          monkeypatch):
    monkeypatch.setattr(stop, "check_seconds", lambda scn: 0.0)
    repair = steps.repair

    def ticking_repair(*a, **k):  # the repair moves the clock one step too, when it has finished
        try:
            return repair(*a, **k)
        finally:
            clock.tick()

    monkeypatch.setattr(steps, "repair", ticking_repair)
    ticking = Ticking(tiny_model, clock)
    out = plan_diffusion("pdm", scenario(), seed=0, options=replace(LOOP, time_limit=clock.limit(5.5)),
                         model=ticking)
    # calls 1-5, the projection after call 5 (the first: a repair), then the stop: no call 6
    assert ticking.calls == 5 and out.info["projection_calls"] == 1
    assert counted["repair"] == 1 and counted["project"] == 0
    assert out.info["timed_out"] and out.info["certificate"]["feasible"]
    assert out.trajectories is not None and counted["checks"] == 1  # the one sample's check, reserved


def test_a_stop_already_past_loads_and_samples_nothing(tiny_model, monkeypatch):
    loads = []
    monkeypatch.setattr(sample, "load_model", lambda *a: loads.append(a))
    out = plan_diffusion("pdm", scenario(), options=LOOP, deadline=time.perf_counter() - 1.0)
    assert out.trajectories is None and out.info["timed_out"] and loads == []
    assert out.info["reason"] == "time limit reached before sampling began"


def test_the_loop_keeps_the_final_checks_time_before_the_stop(tiny_model, clock, counted, monkeypatch):
    # 2 samples: 3 checks of 0.5 steps kept, so a limit of 6.4 steps stops the loop at 4.9:
    # 4 calls, the fifth (ending at 5) not begun, and no projection (with nothing kept, the
    # fifth call and the repair after it would run)
    monkeypatch.setattr(stop, "check_seconds", lambda scn: 0.5 * UNIT)
    ticking = Ticking(tiny_model, clock)
    out = plan_diffusion("pdm", scenario(), seed=0, options=replace(LOOP, samples=2, time_limit=clock.limit(6.4)),
                         model=ticking)
    assert ticking.calls == 4 and out.trajectories is None and counted["repair"] == 0


def test_pp_past_its_stop_is_not_started(monkeypatch):
    import planners.classical.prioritized as prioritized

    calls = []
    monkeypatch.setattr(prioritized, "plan_prioritized", lambda *a, **k: calls.append(1))
    out = plan("pp", scenario(), time_limit=5.0, started=time.perf_counter() - 10.0)
    assert out.trajectories is None and out.info["timed_out"] and calls == []
    assert out.info["reason"] == "time limit reached before pp began"


def test_project_past_its_stop_returns_its_input_without_a_prioritized_plan(monkeypatch):
    import planners.classical.prioritized as prioritized

    calls = []
    monkeypatch.setattr(prioritized, "plan_prioritized", lambda *a, **k: calls.append(1))
    scn = generate("obstacle-dense", seed=910_042)
    out = plan("project", scn, time_limit=5.0, started=time.perf_counter() - 10.0)
    cert = out.info["certificate"]
    assert out.info["timed_out"] and cert["timed_out"] and calls == []
    assert [a["start"] for a in cert["attempts"]] == ["input"] and cert["outer_iterations"] == 0
    np.testing.assert_allclose(out.trajectories, scn.straight_line(), atol=1e-9)


def test_the_command_counts_its_limit_from_its_start(tmp_path, capsys, monkeypatch):
    # the command's start 10 s ago: its 5 s are gone before the planner is reached
    import planners.classical.prioritized as prioritized
    from pdmsim.commands import common

    calls = []
    monkeypatch.setattr(prioritized, "plan_prioritized", lambda *a, **k: calls.append(1))
    monkeypatch.setattr(common, "started", lambda a: time.perf_counter() - 10.0)
    s = tmp_path / "s.json"
    save_scenario(scenario(), s)
    code = main(["plan", str(s), "--method", "pp", "--time-limit", "5", "-o", str(tmp_path / "p.json")])
    assert code == 1 and calls == [] and not (tmp_path / "p.json").exists()
    assert "time limit reached before pp began" in capsys.readouterr().err
    code = main(["project", str(s), str(_straight(tmp_path, s)), "--time-limit", "5", "-o", str(tmp_path / "q.json")])
    assert calls == [] and load_plan(tmp_path / "q.json").info["certificate"]["timed_out"]
    assert "stopped at the time limit (5 s)" in capsys.readouterr().out


def _straight(tmp_path, s):
    out = tmp_path / "straight.json"
    assert main(["plan", str(s), "--method", "straight", "-o", str(out)]) in (0, 1)
    return out


def test_a_command_that_exits_at_once_has_written_and_printed_everything(tmp_path):
    s = tmp_path / "s.json"
    save_scenario(scenario(), s)
    out = tmp_path / "p.json"
    run = subprocess.run([sys.executable, "-m", "pdmsim", "plan", str(s), "--method", "pp", "-o", str(out)],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": ROOT})
    assert run.returncode == 0 and run.stdout.startswith(f"wrote {out}: pp, path length")
    assert load_plan(out).trajectories.shape == (4, scenario().horizon, 2)
