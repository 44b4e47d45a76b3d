"""The diffusion planners PDM, DM and GDM: seeds, the referee's verdicts, guidance, fallbacks.

Two kinds of model: a small randomly initialised Denoiser (a real network, cheap) where only
the sampler's mechanics matter, and the shipped checkpoint where the claim is about plans.
Instances are generator seeds far from the training builds' (``pdmsim.dataset.instance_seed``
draws 63-bit seeds).
"""
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from pdmsim.cli import main
from pdmsim.constraints import check, violation_amounts
from pdmsim.errors import InputError
from pdmsim.generators import generate
from pdmsim.margins import resolve_margins
from pdmsim.scenario import Scenario
from pdmsim.scenario import save_scenario
from planners.diffusion.checkpoint import DEFAULT_CHECKPOINT, save_checkpoint
from planners.diffusion.conditioning import conditioning_from_scenario
from planners.diffusion.denoiser import Denoiser, ModelConfig, ZeroScore
from planners.diffusion.frame import frame_of
from planners.diffusion.guidance import Penalty
from planners.diffusion.sample import SamplerOptions, load_model, plan_diffusion
from planners.diffusion.score_net import NetConfig
from planners.diffusion.steps import Guidance, Projection
from planners.registry import plan

TINY = ModelConfig(net=NetConfig(channels=(16, 16, 16), emb=16, heads=2, groups=4))
# A hard stop far beyond any plan here: a loaded machine must not change what a test sees.
STOP = 600.0
FAST = SamplerOptions(levels=4, steps_per_level=1, projected_levels=2, time_limit=STOP)


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return Denoiser(TINY).eval()


def referee(scn, P):
    return check(scn, P, margins=resolve_margins(scn))


def test_a_seed_fixes_the_sample_and_another_seed_changes_it(tiny_model):
    scn = generate("circle-swap", seed=910_001, n_agents=4)
    opt = replace(FAST, samples=2)
    a = plan_diffusion("dm", scn, seed=3, options=opt, model=tiny_model)
    b = plan_diffusion("dm", scn, seed=3, options=opt, model=tiny_model)
    c = plan_diffusion("dm", scn, seed=4, options=opt, model=tiny_model)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    assert np.abs(a.trajectories - c.trajectories).max() > 1e-4
    pa = plan_diffusion("pdm", scn, seed=3, options=opt, model=tiny_model)
    pb = plan_diffusion("pdm", scn, seed=3, options=opt, model=tiny_model)
    np.testing.assert_array_equal(pa.trajectories, pb.trajectories)


def test_pdm_with_any_model_returns_only_what_the_referee_passes(tiny_model):
    # An untrained network: the projection alone carries feasibility, and says so.
    scn = generate("circle-swap", seed=910_002, n_agents=6)
    out = plan_diffusion("pdm", scn, seed=0, options=FAST, model=tiny_model)
    assert out.trajectories is not None and referee(scn, out.trajectories).feasible
    cert = out.info["certificate"]
    assert cert["feasible"] and out.info["violation_rate_with_margins"] == 0.0
    assert out.info["projection_calls"] == 2 * 1 + 1  # two projected levels of one step, and the final
    assert out.info["network_calls"] == 4 * 1 + 1
    assert set(out.info["projection_starts"]) <= {"input", "warm", "rerouted", "prioritized"}


def test_projection_step_counts_a_rerouted_start_as_a_fallback():
    # This noisy straight line threads a maze of cylinder clusters whose gaps are narrower
    # than an agent: the first projection tries the local start, which stalls, then the
    # repair's non-local starts; the one that certifies is counted and named as the origin.
    scn = generate("obstacle-dense", 36, n_agents=4, n_obstacles=20)
    X = scn.straight_line() + np.random.default_rng(1036).normal(0.0, 0.02, (scn.n_agents, scn.horizon, 2))
    frame = frame_of(scn)
    step = Projection(scn, frame, method="newton")
    x = torch.as_tensor(frame.to_unit(X[None]), dtype=torch.float64)
    y = step(x, -1, 0.002)
    cert = step.result.certificate[0]
    assert cert.attempts[0]["start"] == "input" and not cert.attempts[0]["certified"]
    assert cert.feasible and cert.start in ("rerouted", "prioritized") and step.fallback_steps.tolist() == [1]
    assert step.first_start == [cert.start]
    y2 = step(y, -1, 0.002)  # its own (feasible) output again: the input itself, no fallback
    assert step.result.certificate[0].start == "input"
    assert step.fallback_steps.tolist() == [1] and step.calls == 2
    assert step.origin == [cert.start]  # the warm chain keeps its origin
    assert torch.allclose(y, y2, atol=1e-6)


def test_other_horizon_is_resampled_and_said_so(tiny_model):
    scn = replace(generate("obstacle-dense", seed=910_003), horizon=48)
    out = plan_diffusion("pdm", scn, seed=0, options=FAST, model=tiny_model)
    assert out.trajectories.shape == (scn.n_agents, 48, 2)
    assert out.info["resampled"]["model_horizon"] == 64 and out.info["resampled"]["scenario_horizon"] == 48
    assert referee(scn, out.trajectories).feasible
    # the guided variants penalise plans at the model's horizon too
    for method, opt in (("gdm", FAST), ("pdm", replace(FAST, pdm_guidance=0.2))):
        out = plan_diffusion(method, scn, seed=0, options=opt, model=tiny_model)
        assert out.trajectories.shape == (scn.n_agents, 48, 2)


def capped_pair() -> Scenario:
    """Two discs whose starts are 1 mm apart, the first 1 mm from a cylinder: their margins
    are capped at the start only (``pdmsim.margins``)."""
    return Scenario("capped", "test", np.array([[0.0, 0.0], [1.0, 1.0]]), 30, 0.1,
                    np.array([[0.379, 0.5], [0.379, 0.419]]), np.array([[0.75, 0.55], [0.8, 0.2]]),
                    np.full(2, 0.04), np.full(2, 0.5), np.array([[0.5, 0.5]]), np.array([0.08])).validate()


@pytest.mark.parametrize("case", ["agent-dense", "capped"])
def test_penalty_terms_are_the_referees_violations_squared(case):
    # Each term, back in metres, is the sum of the squared violation amounts that check sees
    # (margins per waypoint: lower at the capped starts).
    scn = generate("agent-dense", seed=910_004) if case == "agent-dense" else capped_pair()
    rng = np.random.default_rng(0)
    P = scn.straight_line() + (0.02 if case == "agent-dense" else 0.001) * rng.standard_normal((scn.n_agents, scn.horizon, 2))
    P[:, 0], P[:, -1] = scn.starts, scn.goals
    if case == "capped":  # both wait at their starts for three steps: too close beyond waypoint 0
        assert np.ptp(resolve_margins(scn), axis=1).min() > 0
        P[:, 1:4] = scn.starts[:, None]
    frame = frame_of(scn)
    terms = Penalty.of(scn, frame, dtype=torch.float64).terms(torch.as_tensor(frame.to_unit(P))[None])
    amounts = violation_amounts(scn, P, margins=resolve_margins(scn))
    for term, kind in (("agent_agent", "agent_agent"), ("agent_obstacle", "agent_obstacle"),
                       ("speed", "velocity"), ("workspace", "workspace"), ("acceleration", "acceleration")):
        expected = float((np.maximum(amounts.get(kind, np.zeros(0)), 0.0) ** 2).sum())  # no amax: none
        assert float(terms[term][0]) * frame.scale**2 == pytest.approx(expected, rel=1e-9, abs=1e-15)
    assert float(terms["agent_agent"][0]) > 0 and float(terms["speed"][0]) > 0
    assert (float(terms["acceleration"][0]) > 0) == scn.has_amax.any()


def test_penalty_sees_what_happens_between_waypoints():
    # A step that jumps over a cylinder and two agents that swap places within one step: no
    # waypoint violates anything, the referee's continuous check does, and so does the penalty.
    scn = Scenario("tunnel", "test", np.array([[0.0, 0.0], [1.0, 1.0]]), 3, 0.1,
                   np.array([[0.3, 0.5], [0.3, 0.8]]), np.array([[0.7, 0.5], [0.7, 0.8]]),
                   np.full(2, 0.02), np.full(2, 3.0), np.array([[0.5, 0.5]]), np.array([0.05])).validate()
    P = np.array([[[0.3, 0.5], [0.7, 0.5], [0.7, 0.5]],
                  [[0.3, 0.8], [0.3, 0.8], [0.7, 0.8]]])
    rep = check(scn, P, margins=0.0)
    assert rep.violations["agent_obstacle"] == 0 and rep.continuous_collisions >= 1 and not rep.feasible
    frame = frame_of(scn)
    terms = Penalty.of(scn, frame, margin=0.0, dtype=torch.float64).terms(torch.as_tensor(frame.to_unit(P))[None])
    assert float(terms["agent_obstacle"][0]) == 0 and float(terms["agent_obstacle_between"][0]) > 0
    swap = np.array([[[0.3, 0.5], [0.6, 0.5], [0.7, 0.5]],
                     [[0.6, 0.52], [0.3, 0.52], [0.7, 0.8]]])  # agents cross within step 0 -> 1
    # (not a valid plan of the scenario: only the pair term is read)
    t = Penalty.of(scn, frame, margin=0.0, dtype=torch.float64).terms(torch.as_tensor(frame.to_unit(swap))[None])
    assert float(t["agent_agent"][0]) == 0 and float(t["agent_agent_between"][0]) > 0


def test_penalty_margins_follow_the_plans_horizon():
    # GDM penalises plans at the model's horizon: the per-waypoint margins are resampled to it,
    # the cap at the start and the full margin from the second waypoint on kept.
    scn = capped_pair()
    frame = frame_of(scn)
    full = scn.radii[:, None] + resolve_margins(scn)
    pen = Penalty.of(scn, frame, dtype=torch.float64, horizon=59)
    clear = pen.clear.numpy() * frame.scale
    assert clear.shape == (2, 59)
    np.testing.assert_allclose(clear[:, 0], full[:, 0])
    np.testing.assert_allclose(clear[:, 2:], np.broadcast_to(full[:, -1:], (2, 57)))
    np.testing.assert_allclose(Penalty.of(scn, frame, dtype=torch.float64).clear.numpy() * frame.scale, full)


def test_guidance_step_lowers_the_penalty_it_guides_on():
    scn = generate("circle-swap", seed=910_005, n_agents=8)
    cond, frame = conditioning_from_scenario(scn, batch=3)
    g = torch.Generator().manual_seed(0)
    x = cond.straight_line(scn.horizon) + 0.02 * torch.randn((3, 8, scn.horizon, 2), generator=g)
    pen = Penalty.of(scn, frame)
    before = pen(x)
    after = Guidance(pen, weight=0.1, n_steps=3)(x, 5, 0.01)
    assert torch.all(pen(after) < 0.5 * before), (before, pen(after))
    assert torch.equal(after[:, :, 0], x[:, :, 0]) and torch.equal(after[:, :, -1], x[:, :, -1])
    # PDM's variant guides only the levels before the projected ones
    early = Guidance(pen, weight=0.1, n_steps=3, until_level=4)
    assert torch.equal(early(x, 4, 0.01), x) and torch.equal(early(x, -1, 0.01), x)
    assert torch.all(pen(early(x, 3, 0.01)) < 0.5 * before)


def test_cuda_refused_in_one_line_where_absent(tiny_model):
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present: nothing to refuse")
    with pytest.raises(InputError, match="--device cuda"):
        plan_diffusion("dm", generate("obstacle-dense", seed=1), options=SamplerOptions(device="cuda"),
                       model=tiny_model)


def test_cli_plan_with_a_checkpoint_file_and_its_options(tmp_path, capsys, tiny_model):
    ckpt = tmp_path / "tiny.pt"
    save_checkpoint(ckpt, tiny_model.state_dict(), TINY, {"note": "random weights, for tests"})
    scn = generate("circle-swap", seed=910_006, n_agents=4)
    save_scenario(scn, tmp_path / "s.json")
    out = tmp_path / "p.json"
    code = main(["plan", str(tmp_path / "s.json"), "--method", "pdm", "--checkpoint", str(ckpt),
                 "--levels", "4", "--steps-per-level", "1", "--projected-levels", "2",
                 "--projection", "newton", "--seed", "5", "-o", str(out)])
    assert code == 0, capsys.readouterr().err
    d = json.loads(out.read_text())
    assert d["method"] == "pdm" and d["info"]["seed"] == 5 and d["info"]["checkpoint"] == str(ckpt)
    assert d["info"]["sampler"]["projection"] == "newton" and d["info"]["certificate"]["method"] == "newton"
    assert referee(scn, np.array(d["trajectories"])).feasible
    code = main(["plan", str(tmp_path / "s.json"), "--method", "pdm", "--checkpoint", str(tmp_path / "none.pt"),
                 "-o", str(tmp_path / "q.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "none.pt" in err[0] and not (tmp_path / "q.json").exists()


# ------------------------------------------------------------------ the shipped checkpoint

def shipped():
    assert DEFAULT_CHECKPOINT.is_file(), f"{DEFAULT_CHECKPOINT}: the shipped checkpoint is missing"


def _the_models_own_plan(scn, out) -> bool:
    """PDM's plan passes the referee and its first certified projection started from the
    model's own sample, with no non-local step: what only a model that has learned the
    instance's routes achieves (projected noise needs a re-routed or prioritized start)."""
    return (out.trajectories is not None and referee(scn, out.trajectories).feasible
            and out.info["certificate"]["feasible"] and out.info["first_start"] == "sample"
            and out.info["fallback_steps"] == 0)


@pytest.mark.parametrize("family,seed,n", [("obstacle-dense", 920_001, None), ("narrow-corridor", 920_002, None),
                                            ("circle-swap", 920_003, 8)])
def test_pdm_with_the_shipped_checkpoint_passes_the_referee(family, seed, n):
    shipped()
    scn = generate(family, seed=seed, n_agents=n)
    out = plan("pdm", scn, seed=0, time_limit=STOP)
    assert out.trajectories is not None, out.info.get("reason")
    assert referee(scn, out.trajectories).feasible and check(scn, out.trajectories).feasible
    assert out.info["certificate"]["feasible"] and out.info["first_start"] in ("sample", "rerouted", "prioritized")
    if family != "obstacle-dense":  # corridors and swaps: the model's own routes
        assert _the_models_own_plan(scn, out), (out.info["first_start"], out.info["fallback_steps"])


def test_the_plan_of_projected_noise_is_not_the_models_own():
    # The negative control of the test above: the same loop with a zero score fails
    # ``_the_models_own_plan`` (its first projection needs a non-local start).
    shipped()
    model, _, _ = load_model(None)
    scn = generate("narrow-corridor", seed=920_002)
    out = plan_diffusion("pdm", scn, seed=0, options=SamplerOptions(time_limit=STOP), model=ZeroScore(model))
    assert not _the_models_own_plan(scn, out)
    assert out.info.get("first_start") != "sample"


def test_dm_violations_are_measured_and_reported():
    # DM returns its sample as it is: on these circle swaps of 8 it collides, and the plan's
    # record says so with the referee's own rate. A DM that projected, or hid a failed
    # sample behind a feasible one, would report 0 here.
    shipped()
    for seed in (920_011, 920_012):
        scn = generate("circle-swap", seed=seed, n_agents=8)
        out = plan("dm", scn, seed=0)
        assert out.trajectories is not None  # DM returns its sample, feasible or not
        rep = check(scn, out.trajectories, margins=resolve_margins(scn))
        assert not rep.feasible and rep.violation_rate > 0.1
        assert out.info["violation_rate_with_margins"] == pytest.approx(rep.violation_rate, abs=1e-5)
        assert out.info["feasible_samples"] == 0


def test_gdm_ends_with_less_penalty_than_dm_from_the_same_noise():
    shipped()
    dm_pen, gdm_pen = 0.0, 0.0
    for seed in (920_021, 920_022, 920_023):
        scn = generate("agent-dense", seed=seed, n_agents=8)
        pen = Penalty.of(scn, dtype=torch.float64)
        unit = lambda P: torch.as_tensor(frame_of(scn).to_unit(P))[None]  # noqa: E731
        dm_pen += float(pen(unit(plan("dm", scn, seed=1).trajectories)))
        gdm_pen += float(pen(unit(plan("gdm", scn, seed=1).trajectories)))
    assert gdm_pen < 0.5 * dm_pen, (gdm_pen, dm_pen)


def test_pdm_whose_first_projection_certifies_from_the_sample_says_so():
    # The shipped model's sample on this corridor instance projects locally: the first
    # projection's attempts hold only the local one, and the plan's record says ``sample``.
    shipped()
    scn = generate("narrow-corridor", seed=920_002, n_agents=4)
    out = plan_diffusion("pdm", scn, seed=0, options=SamplerOptions(time_limit=STOP))
    assert out.trajectories is not None, out.info.get("reason")
    assert referee(scn, out.trajectories).feasible and out.info["certificate"]["feasible"]
    assert out.info["first_start"] == "sample" and out.info["fallback_steps"] == 0
    assert sum(out.info["projection_starts"].values()) == out.info["projection_calls"]


def test_pdm_first_projection_tries_the_sample_even_where_most_agents_are_clustered(tiny_model, monkeypatch):
    # The repair skips the local try where most agents run deep through cylinder clusters;
    # PDM's first projection must not: certifying the model's own sample is the method.
    import planners.diffusion.steps as ST
    import planners.repair as R

    scn = generate("obstacle-dense", seed=910_004, n_agents=4)
    monkeypatch.setattr(R, "clustered_agents", lambda *a, **k: np.arange(scn.n_agents))
    seen = []
    real = ST.repair
    monkeypatch.setattr(ST, "repair", lambda *a, **kw: seen.append(kw.get("policy")) or real(*a, **kw))
    plan_diffusion("pdm", scn, seed=0, options=replace(FAST, steps_per_level=1), model=tiny_model)
    first = seen[0]
    assert first.crowded_share is None and first.local_outer == FAST.local_outer
    assert R._local_budget(scn, scn.straight_line(), None, first, None, "m") == FAST.local_outer
    assert R._local_budget(scn, scn.straight_line(), None, R.RepairPolicy(), None, "m") == 0


def test_device_auto_picks_cuda_only_where_torch_sees_it():
    import torch

    from planners.diffusion.sample import SamplerOptions

    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert SamplerOptions().device == "auto"
    assert SamplerOptions().validated().device == want
    assert SamplerOptions(device="cpu").validated().device == "cpu"


def test_pdm_at_fleet_size_projects_fewer_levels_locally_and_repairs_the_last(tiny_model, monkeypatch):
    # From FLEET_AGENTS agents on (lowered here to this scenario's 6) the loop projects the
    # steps of fleet_levels levels, the warm steps locally within local_outer outer
    # iterations, and only the first projection is a repair: once it certified, the final
    # projection is a local warm step too (a fleet's repair is not repeated).
    import planners.diffusion.sample as S
    import planners.diffusion.steps as ST

    scn = generate("circle-swap", seed=910_002, n_agents=6)
    opt = replace(FAST, steps_per_level=2)
    calls = []
    for kind in ("project", "repair"):
        real = getattr(ST, kind)
        monkeypatch.setattr(ST, kind, lambda *a, _f=real, _k=kind, **kw: calls.append((_k, kw.get("max_outer")))
                            or _f(*a, **kw))
    plain = plan_diffusion("pdm", scn, seed=0, options=opt, model=tiny_model)
    assert "fleet" not in plain.info and plain.info["projection_calls"] == 2 * 2 + 1
    assert [k for k, _ in calls] == ["repair"] * 5
    calls.clear()
    monkeypatch.setattr(S, "FLEET_AGENTS", 6)
    out = plan_diffusion("pdm", scn, seed=0, options=opt, model=tiny_model)
    assert out.info["fleet"]["projected_levels"] == 1 and out.info["fleet"]["asked"] == 2
    assert out.info["projection_calls"] == 1 * 2 + 1
    assert calls == [("repair", None), ("project", opt.local_outer), ("project", opt.local_outer)]
    assert out.trajectories is not None and referee(scn, out.trajectories).feasible
    assert out.info["fleet"]["kept_steps"] == [0]  # every call certified: nothing kept back
    whole = plan_diffusion("pdm", scn, seed=0, options=replace(opt, fleet_levels=None), model=tiny_model)
    assert whole.info["fleet"]["projected_levels"] == 2 and whole.info["projection_calls"] == 2 * 2 + 1


def test_a_fleet_projection_keeps_the_last_certified_plan_where_a_step_does_not_certify():
    # A fleet's loop (Projection(fleet=True)): the first call certifies the straight line of a
    # circle swap of 4 (repaired); a later call on a sample (every agent on one spot) that the
    # exact warm step cannot certify within one outer iteration returns the certified plan
    # again, its certificate and start with it; the final call (level -1) is then local as
    # well. Without fleet the uncertified projection is the result.
    scn = generate("circle-swap", seed=3, n_agents=4)
    frame = frame_of(scn)
    line = torch.as_tensor(frame.to_unit(scn.straight_line())[None])
    bad = line.clone()
    bad[0, :, 1:-1] = bad[0, :, 1:-1].mean(dim=0, keepdim=True)  # every agent on one spot
    for fleet in (True, False):
        proj = Projection(scn, frame, method="newton", real_time=False, local=True, step_outer=1, fleet=fleet)
        first = proj(line, 0, 0.1)
        assert proj.result.feasible
        out = proj(bad, 1, 0.1)
        if fleet:
            assert proj.result.feasible and proj.kept_steps.tolist() == [1]
            assert torch.equal(out, first) and proj.result.certificate[0].start == "input"
            proj(bad, -1, 0.1)  # local, not a repair: within one outer iteration it keeps the plan again
            assert proj.result.feasible and proj.kept_steps.tolist() == [2]
        else:
            assert not proj.result.feasible and proj.kept_steps is None
