"""Rendering detail chosen from the scene: a 256-robot fleet is drawn coarser where the
frame cannot show the difference, a small scene as before; simplified plans and trails stay
within their tolerance of every point."""
import math

import pdmsim  # noqa: F401  (first: it picks the GL backend before mujoco is imported)
import mujoco
import numpy as np
import pytest

from pdmsim import frame_marks, gl, overlay, playback, render, render_detail
from pdmsim.bench.suites import load_suite
from pdmsim.polyline import knots_upto, stream_knots
from pdmsim.world import build_world

W, H = 320, 240


@pytest.fixture(scope="module")
def fleet():
    """The world of SCALE256 instance 0 (256 robots, 100 cylinders in a 4 m square)."""
    return build_world(load_suite("SCALE256").scenarios[0])


@pytest.fixture(scope="module")
def small():
    """The world of OD2 instance 0 (4 robots, 20 cylinders in a 1 m square)."""
    return build_world(load_suite("OD2").scenarios[0])


def detail_of(world, detail="auto", size=(W, H)):
    q = world.initial_qpos()[None]
    return render.frame_detail(world.model, q, width=size[0], height=size[1], fit_arena=True,
                               detail=detail)


def start_radius(world):
    gid = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_GEOM, "start_0")
    return float(world.model.geom_size[gid][0])


def test_a_large_fleet_is_drawn_coarser_where_the_frame_cannot_show_it(fleet, small):
    own = fleet.model.vis.quality
    big = detail_of(fleet)
    # robots ~3 px wide, cylinders up to ~9 px: fewer facets, flat stacks, simplified lines
    assert render_detail.MIN_SLICES <= big.numslices < own.numslices
    assert big.numstacks == render_detail.FLAT_STACKS < own.numstacks
    assert big.offsamples == own.offsamples  # anti-aliasing is kept
    assert big.buffer == (W, H) and big.line_tol_m > 0 and not big.full
    # at 320x240 the 4 m arena is about 54 px/m: a start ring has no visible hole -> a disc
    assert big.px_per_m == pytest.approx(H / render.arena_fovy(fleet.model, W, H))
    assert big.ring_segments(start_radius(fleet), 1.5, 16) == 0
    # the same fleet at 4x the pixels gets more facets
    assert detail_of(fleet, size=(4 * W, 4 * H)).numslices > big.numslices
    # a small scene keeps the model's facets and full rings
    few = detail_of(small)
    assert few.numslices == small.model.vis.quality.numslices
    assert few.ring_segments(start_radius(small), 1.5, 16) == 16
    # "full" is the model's own settings with every overlay point
    full = detail_of(fleet, "full")
    assert (full.numslices, full.numstacks, full.offsamples) == \
        (own.numslices, own.numstacks, own.offsamples)
    assert full.full and full.line_tol_m == 0 and full.buffer is None
    assert full.ring_segments(start_radius(fleet), 1.5, 16) == 16


def test_chosen_settings_reach_the_models_copy_only(fleet):
    big = detail_of(fleet)
    copy = big.apply(fleet.model)
    assert copy.vis.quality.numslices == big.numslices
    assert (copy.vis.global_.offwidth, copy.vis.global_.offheight) == (W, H)
    assert fleet.model.vis.quality.numslices == 28 and fleet.model.vis.global_.offwidth == 1920


def test_curved_geoms_keep_their_stacks():
    xml = """<mujoco><worldbody>
      <camera name="top" pos="0 0 2" projection="orthographic" fovy="1"/>
      <geom type="sphere" size="0.05"/></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    d = render.frame_detail(model, np.zeros((1, 0)), width=W, height=H)
    assert d.numstacks == model.vis.quality.numstacks


@pytest.mark.parametrize("r_px", [0.5, 1.4, 3.0, 9.0, 40.0])
def test_polygon_sides_are_the_fewest_within_the_sagitta(r_px):
    n = render_detail.polygon_sides(r_px)
    sagitta = lambda k: r_px * (1 - math.cos(math.pi / k))  # noqa: E731
    assert sagitta(n) <= render_detail.SAGITTA_PX + 1e-12
    assert n == 3 or sagitta(n - 1) > render_detail.SAGITTA_PX


def _dist_to_polyline(p, pts):
    """Distance of point p (2,) to the polyline through pts (K, 2)."""
    if len(pts) == 1:
        return float(np.linalg.norm(p - pts[0]))
    a, b = pts[:-1], pts[1:]
    d = b - a
    dd = np.maximum((d * d).sum(1), 1e-300)
    t = np.clip(((p - a) * d).sum(1) / dd, 0, 1)
    return float(np.linalg.norm(p - (a + t[:, None] * d), axis=1).min())


def test_trails_stay_within_tolerance_at_every_frame():
    rng = np.random.default_rng(3)
    steps = rng.normal(0, 0.01, size=(120, 3, 2))
    steps[:, 0] = [0.01, 0.0]          # agent 0 goes straight
    steps[60:, 1] = 0.0                # agent 1 stops half way
    paths = np.cumsum(steps, axis=0)   # agent 2: a random walk
    tol = 0.004
    knots = stream_knots(paths, tol, max_run=40)
    assert knots[0].all()
    for f in range(len(paths)):
        keep = knots_upto(knots, f)
        for i in range(3):
            line = paths[: f + 1][keep[:, i], i]
            worst = max(_dist_to_polyline(p, line) for p in paths[: f + 1, i])
            assert worst <= tol + 1e-12, (f, i, worst)
    # the straight one keeps a knot only where a run is cut (every 39 points)
    assert knots[:, 0].sum() == len(range(0, 119, 39))
    assert knots[:, 2].sum() > 30       # the walk needs many
    # tolerance 0 keeps every point that bends
    assert stream_knots(paths[:, 2:], 0.0)[:-1].all()


def test_simplified_plans_leave_room_for_every_agents_trail():
    """256 straight plans fit in one segment each; the budget is shared, not per agent."""
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    scene = mujoco.MjvScene(model, maxgeom=600)
    t = np.linspace(0, 1, 64)[:, None, None]
    a = np.random.default_rng(0).uniform(0, 4, (1, 256, 2))
    b = np.random.default_rng(1).uniform(0, 4, (1, 256, 2))
    paths = a * (1 - t) + b * t                                        # (64, 256, 2)
    knots = knots_upto(stream_knots(paths, 1e-6), 63)
    added = overlay.add_polylines(scene, paths, np.ones((256, 4)), 1.0, 0.004, 64, knots)
    assert added == 256 and scene.ngeom == 256
    # every point, too many for the free slots: each agent gets an equal share
    scene.ngeom = 0
    added = overlay.add_polylines(scene, paths, np.ones((256, 4)), 1.0, 0.004, 64)
    assert added == 512 and scene.ngeom == 512  # 600 // 256 = 2 each


def test_small_marks_become_discs_and_share_pixels(fleet):
    big = detail_of(fleet)
    model = big.apply(fleet.model)
    scene = mujoco.MjvScene(model, maxgeom=2000)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "start_0")
    colors = render.agent_rgba(model, 256)
    ends = frame_marks.EndpointMarks(model, render._named_geoms(model, "start_"),
                                     render._named_geoms(model, "goal_"), colors, 1.5, big)
    assert np.allclose(model.geom_rgba[gid], colors[0])   # the start marker is the mark now
    assert model.geom_size[gid][0] > fleet.model.geom_size[gid][0]
    ends.add(scene)
    assert scene.ngeom == 2 * 256                          # only the goals' crosses
    scene.ngeom = 0
    x0, x1 = 100.1 / big.px_per_m, 100.4 / big.px_per_m  # both in pixel column 100
    rings = np.array([[x0, 1.0, 0.03, 0.1], [x1, 1.0, 0.03, 0.1], [2.0, 2.0, 0.03, 0.1]])
    frame_marks.add_contact_rings(scene, rings, 2.0, big)
    assert scene.ngeom == 4                                # two places: casing + red each
    assert all(scene.geoms[k].type == mujoco.mjtGeom.mjGEOM_CYLINDER for k in range(4))


@pytest.fixture(scope="module")
def gl_ok():
    if gl.gl_backend() is None:
        pytest.skip("no GL backend")
    gl.require_gl()


def test_a_small_scenes_video_looks_as_before(small, gl_ok, tmp_path):
    """The frames of a 4-robot run with everything a video draws: auto and full detail
    differ in a few edge pixels only, and the video file is written."""
    from pdmsim.execute import simulate

    scn = small.scenario
    every = int(round(0.2 / small.model.opt.timestep))
    ex = simulate(scn, scn.straight_line(), world=small, record_every=every)
    frames = {d: list(playback.execution_frames(small, ex, plan=scn.straight_line(), detail=d))
              for d in ("full", "auto")}
    assert len(frames["auto"]) == len(frames["full"]) >= 3
    for a, b in zip(frames["full"], frames["auto"]):
        delta = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
        assert (delta > 8).mean() < 0.01
    out = playback.render_execution(small, ex, tmp_path / "run.mp4", plan=scn.straight_line())
    assert out.stat().st_size > 1000


def test_a_large_fleet_renders_with_its_trails(fleet, gl_ok):
    """At 256 robots every agent's trail is drawn: the plan lines share the scene's geom
    budget with the trails instead of taking the slots the trails need."""
    scn = fleet.scenario
    s = np.linspace(0, 1, 3)[:, None, None]
    xy = scn.starts[None] * (1 - s) + scn.goals[None] * s
    q = np.zeros((3, fleet.model.nq))
    q[:, fleet.qadr] = xy
    bare = list(render.iter_frames(fleet.model, q, width=W, height=H, fit_arena=True,
                                   plan=np.swapaxes(xy, 0, 1), endpoints=True))[-1]
    drawn = list(render.iter_frames(fleet.model, q, width=W, height=H, fit_arena=True,
                                    plan=np.swapaxes(xy, 0, 1), endpoints=True, trails=xy))[-1]
    assert drawn.shape == (H, W, 3)
    changed = np.abs(drawn.astype(int) - bare.astype(int)).max(axis=2) > 30
    assert changed.mean() > 0.05  # 256 full-colour trails cover a good part of the arena
