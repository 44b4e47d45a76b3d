"""Off-screen rendering and video files, on a small hand-written MJCF model.

Two disc agents (red ``agent_0``, blue ``agent_1``) on slide joints over a light floor, seen by
an orthographic ``top`` camera whose view is 1 m tall, centred on (0.5, 0.5): a world point
(x, y) then lands on pixel column W/2 + (x - 0.5) H and row H/2 - (y - 0.5) H.
"""
import colorsys
import types

import pdmsim  # noqa: F401  (first: it picks the GL backend before mujoco is imported)
import imageio.v2 as iio2
import imageio.v3 as iio
import mujoco
import numpy as np
import pytest

from pdmsim import gl, playback, render
from pdmsim.errors import InputError

W, H = 160, 120

XML = """
<mujoco>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0.5 0.5 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="0.5 0.5 0" size="1 1 0.1" rgba="0.9 0.9 0.9 1"/>
    <camera name="top" pos="0.5 0.5 2" projection="orthographic" fovy="1"/>
    <camera name="side" pos="0.5 -1.5 1" xyaxes="1 0 0 0 0.5 1"/>
    <body name="agent_0">
      <joint name="agent_0_x" type="slide" axis="1 0 0"/>
      <joint name="agent_0_y" type="slide" axis="0 1 0"/>
      <geom name="agent_0" type="cylinder" size="0.05 0.02" pos="0 0 0.03" rgba="0.9 0.1 0.1 1"/>
    </body>
    <body name="agent_1">
      <joint name="agent_1_x" type="slide" axis="1 0 0"/>
      <joint name="agent_1_y" type="slide" axis="0 1 0"/>
      <geom name="agent_1" type="cylinder" size="0.05 0.02" pos="0 0 0.03" rgba="0.1 0.2 0.9 1"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(XML)


@pytest.fixture(scope="module")
def gl_ok():
    """Skip only where no backend exists at all; a chosen backend that fails is a failure."""
    if gl.gl_backend() is None:
        with pytest.raises(gl.RenderUnavailable) as err:
            gl.require_gl()
        pytest.skip(f"no GL backend: {err.value}")
    gl.require_gl()


def pixel(x, y):
    """(row, col) of world point (x, y) in the top camera's W x H image."""
    return int(round(H / 2 - (y - 0.5) * H)), int(round(W / 2 + (x - 0.5) * H))


def qpos_of(xy):
    """(F, 4) qpos from agent positions (F, 2, 2)."""
    return np.asarray(xy, dtype=float).reshape(len(xy), 4)


def moving_xy(n_frames):
    """(F, 2, 2): agent 0 goes left to right along y = 0.3, agent 1 right to left at y = 0.7."""
    s = np.linspace(0.0, 1.0, n_frames)
    a0 = np.stack([0.2 + 0.6 * s, np.full_like(s, 0.3)], axis=1)
    a1 = np.stack([0.8 - 0.6 * s, np.full_like(s, 0.7)], axis=1)
    return np.stack([a0, a1], axis=1)


def is_red(px):
    r, g, b = (int(v) for v in px)
    return r > g + 60 and r > b + 60


def is_blue(px):
    r, g, b = (int(v) for v in px)
    return b > r + 60 and b > g + 40


# ----------------------------------------------------------------------------- backend

def test_backend_is_chosen_and_works(gl_ok):
    import os

    backend = gl.gl_backend()
    assert backend is not None and gl.require_gl() == backend
    if backend in ("egl", "osmesa"):  # headless: PyOpenGL must agree with MuJoCo
        assert os.environ["MUJOCO_GL"] == os.environ["PYOPENGL_PLATFORM"] == backend


def test_missing_backend_names_the_fix(monkeypatch):
    monkeypatch.setattr(gl, "_BACKEND", None)
    monkeypatch.setattr(gl, "_VERIFIED", None)
    monkeypatch.setattr(gl, "_PROBE_ERRORS", {"egl": "libEGL.so.1 not found"})
    with pytest.raises(gl.RenderUnavailable) as err:
        gl.require_gl()
    msg = str(err.value)
    assert "\n" not in msg and "libEGL.so.1 not found" in msg
    assert "libegl1" in msg and "libosmesa6" in msg and "MUJOCO_GL" in msg
    assert isinstance(err.value, InputError)  # the command turns it into one line, exit 2


# ----------------------------------------------------------------------------- frames

def test_frames_show_the_agents_where_they_are(model, gl_ok):
    xy = moving_xy(3)
    frames = render.render_frames(model, qpos_of(xy), width=W, height=H)
    assert frames.shape == (3, H, W, 3) and frames.dtype == np.uint8
    assert frames.std() > 10
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1  # they moved
    for f in (0, 2):
        (x0, y0), (x1, y1) = xy[f]
        assert is_red(frames[f][pixel(x0, y0)]), frames[f][pixel(x0, y0)]
        assert is_blue(frames[f][pixel(x1, y1)]), frames[f][pixel(x1, y1)]
    # where agent 0 was at the start, frame 2 shows floor: neither red nor blue
    floor = frames[2][pixel(*xy[0, 0])]
    assert not is_red(floor) and not is_blue(floor) and floor.min() > 150


def test_trails_follow_the_paths(model, gl_ok):
    xy = moving_xy(5)
    plain = render.render_frames(model, qpos_of(xy), width=W, height=H)
    trailed = render.render_frames(model, qpos_of(xy), width=W, height=H, trails=xy,
                                   trail_px=3)
    mid0 = pixel(0.5, 0.3)  # halfway along agent 0's path, which it left two frames ago
    mid1 = pixel(0.5, 0.7)
    assert not is_red(plain[-1][mid0]) and is_red(trailed[-1][mid0])
    assert not is_blue(plain[-1][mid1]) and is_blue(trailed[-1][mid1])
    assert not is_red(trailed[0][mid0])  # frame 0 has no trail yet
    far = pixel(0.5, 0.1)  # away from both paths: untouched
    assert np.array_equal(plain[-1][far], trailed[-1][far])


def test_trail_colors_override(model, gl_ok):
    xy = moving_xy(3)
    green = np.array([[0.1, 0.9, 0.1], [0.1, 0.9, 0.1]])
    frames = render.render_frames(model, qpos_of(xy), width=W, height=H, trails=xy,
                                  trail_colors=green, trail_px=3)
    r, g, b = (int(v) for v in frames[-1][pixel(0.35, 0.3)])
    assert g > r + 60 and g > b + 60


def test_trails_stay_within_maxgeom(model):
    scene = mujoco.MjvScene(model, maxgeom=30)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mujoco.mjv_updateScene(model, data, mujoco.MjvOption(), None, mujoco.MjvCamera(),
                           mujoco.mjtCatBit.mjCAT_ALL, scene)
    before = scene.ngeom
    rng = np.random.default_rng(0)
    path = rng.uniform(0, 1, size=(500, 2, 2))
    render._add_trails(scene, path, np.ones((2, 4)), 2.0, 0.02, max_segments=1000)
    assert before < scene.ngeom <= scene.maxgeom
    scene.ngeom = before
    render._add_trails(scene, path, np.ones((2, 4)), 2.0, 0.02, max_segments=5)
    assert scene.ngeom == before + 2 * 5
    # the first and the newest points are knots: agent 0's trail runs from path[0] to path[-1]
    first, last = scene.geoms[before], scene.geoms[before + 4]
    assert first.type == mujoco.mjtGeom.mjGEOM_LINE
    assert np.allclose(first.pos[:2], path[0, 0])
    end = last.pos + last.mat.reshape(3, 3)[:, 2] * last.size[2]  # a line runs along its z axis
    assert np.allclose(end, [*path[-1, 0], 0.02])


def test_other_camera_renders(model, gl_ok):
    frames = render.render_frames(model, qpos_of(moving_xy(1)), camera="side", width=W, height=H)
    assert frames.shape == (1, H, W, 3) and frames.std() > 10


def test_bad_render_input_is_one_clear_line(model):
    q = qpos_of(moving_xy(2))
    with pytest.raises(InputError, match=r"nq = 4"):
        render.render_frames(model, q[:, :3])
    with pytest.raises(InputError, match=r"camera 'nope' is not in the model \(cameras: top, side\)"):
        render.render_frames(model, q, camera="nope")
    with pytest.raises(InputError, match=r"offwidth"):
        render.render_frames(model, q, width=1000, height=240)
    with pytest.raises(InputError, match=r"trails must have shape"):
        render.render_frames(model, q, trails=np.zeros((3, 2, 2)))
    bad = q.copy()
    bad[1, 0] = np.nan
    with pytest.raises(InputError, match=r"qpos frame 1 is not finite"):
        render.render_frames(model, bad)


# ----------------------------------------------------------------------------- video files

def distinct_frames(n, h=H, w=W):
    """(n, h, w, 3) uint8: a bright square that moves, so every frame differs."""
    frames = np.full((n, h, w, 3), 40, dtype=np.uint8)
    for k in range(n):
        frames[k, 20:60, 10 + 10 * k: 50 + 10 * k] = (230, 200, 30)
    return frames


def read_mp4(path):
    """(frames (F, H, W, 3), ffmpeg metadata) of an mp4 file."""
    reader = iio2.get_reader(path, format="FFMPEG")
    try:
        return np.stack([f for f in reader]), reader.get_meta_data()
    finally:
        reader.close()


def test_mp4_reads_back(tmp_path):
    frames = distinct_frames(6)
    out = render.write_video(frames, tmp_path / "run.mp4", fps=12.5)
    assert out == tmp_path / "run.mp4"
    back, meta = read_mp4(out)
    assert back.shape == (6, H, W, 3)
    assert meta["fps"] == pytest.approx(12.5, rel=1e-3)
    assert np.abs(back.astype(int) - frames.astype(int)).mean() < 4  # lossy, but close
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mp4"]  # no temp file left


def test_mp4_odd_size_is_padded_to_even(tmp_path):
    frames = distinct_frames(3, h=61, w=81)
    out = render.write_video(iter(list(frames)), tmp_path / "odd.mp4", fps=10)
    reader = iio2.get_reader(out, format="FFMPEG")
    try:
        back = np.stack([f for f in reader])
    finally:
        reader.close()
    assert back.shape == (3, 62, 82, 3)


def test_gif_reads_back(tmp_path):
    frames = distinct_frames(5)
    out = render.write_video(frames, tmp_path / "run.gif", fps=20)
    back = iio.imread(out, index=None)
    assert back.shape[:3] == (5, H, W)
    assert np.abs(back[..., :3].astype(int) - frames.astype(int)).max() < 30
    assert iio.immeta(out, index=0)["duration"] == pytest.approx(50, abs=10)  # ms per frame


@pytest.mark.parametrize("name", ["run.avi", "run", "run.MP4.txt"])
def test_bad_video_suffix(tmp_path, name):
    with pytest.raises(InputError, match=r"use \.mp4 or \.gif"):
        render.write_video(distinct_frames(2), tmp_path / name, fps=10)
    assert list(tmp_path.iterdir()) == []


def test_unwritable_video_path(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    with pytest.raises(InputError, match=r"does not exist") as err:
        render.write_video(distinct_frames(2), blocker / "run.mp4", fps=10)
    assert "\n" not in str(err.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_failure_mid_video_leaves_no_file(tmp_path, suffix):
    good = list(distinct_frames(3))
    frames = good + [np.zeros((10, 10, 3), dtype=np.uint8)]  # wrong size, after three good ones
    target = tmp_path / f"run{suffix}"
    target_old = tmp_path / f"old{suffix}"
    with pytest.raises(InputError, match=r"frame 3 must be a uint8 array of shape"):
        render.write_video(frames, target, fps=10)
    assert list(tmp_path.iterdir()) == []
    # an existing file is kept as it was
    target_old.write_bytes(b"old")
    with pytest.raises(InputError):
        render.write_video(frames, target_old, fps=10)
    assert target_old.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == [target_old.name]


def test_bad_fps_and_empty(tmp_path):
    with pytest.raises(InputError, match=r"fps must be a positive number"):
        render.write_video(distinct_frames(2), tmp_path / "a.mp4", fps=0)
    with pytest.raises(InputError, match=r"no frames"):
        render.write_video([], tmp_path / "a.mp4", fps=10)
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- executions

def test_execution_fps_is_real_time():
    assert playback.execution_fps(np.arange(10) * 0.04) == pytest.approx(25.0)
    assert playback.execution_fps([0.0]) == 25.0
    with pytest.raises(InputError, match=r"frame times must increase"):
        playback.execution_fps([0.0, 0.0, 0.0])


def test_render_execution_writes_a_real_time_video(model, gl_ok, tmp_path):
    xy = moving_xy(4)
    execution = types.SimpleNamespace(frames_qpos=qpos_of(xy), frame_times=np.arange(4) * 0.1,
                                      frame_xy=xy)
    world = types.SimpleNamespace(model=model)
    out = playback.render_execution(world, execution, tmp_path / "run.mp4", width=W, height=H)
    back, meta = read_mp4(out)
    assert back.shape == (4, H, W, 3)
    assert meta["fps"] == pytest.approx(10.0, rel=1e-3)
    x, y = xy[-1, 0]
    assert is_red(back[-1][pixel(x + 0.035, y)])  # on the disc, beside its number


def test_render_execution_of_a_simulated_plan(gl_ok, tmp_path):
    """The real chain: scenario -> world.py -> execute.py -> render.py -> mp4."""
    from conftest import scenario_dict

    from pdmsim.execute import simulate
    from pdmsim.scenario import Scenario
    from pdmsim.world import agent_color, build_world

    scn = Scenario.from_dict(scenario_dict(agents=[
        {"start": [0.2, 0.3], "goal": [0.8, 0.3], "radius": 0.05, "vmax": 0.8},
        {"start": [0.8, 0.7], "goal": [0.2, 0.7], "radius": 0.05, "vmax": 0.8}]))
    world = build_world(scn)
    every = int(round(0.4 / world.model.opt.timestep))  # a frame per 0.4 s of sim time
    ex = simulate(scn, scn.straight_line(), world=world, record_every=every)
    out = playback.render_execution(world, ex, tmp_path / "run.gif", width=W, height=H)
    back = iio.imread(out, index=None)[..., :3]
    assert back.shape[1:3] == (H, W) and 2 <= len(back) <= len(ex.frame_times)
    assert iio.immeta(out, index=0)["duration"] == pytest.approx(400, abs=10)  # real time
    # the top camera is fitted to the arena and its walls at this aspect, centred at 0.5
    span = render.arena_fovy(world.model, W, H)
    last = back[-1]
    hues = [colorsys.rgb_to_hsv(*agent_color(i)[:3])[0] for i in range(2)]
    for i in range(2):
        x, y = ex.frame_xy[-1, i]
        x += 0.035  # beside the agent's number
        row = int(round(H / 2 - (y - 0.5) * H / span))
        col = int(round(W / 2 + (x - 0.5) * H / span))
        h, sat, _ = colorsys.rgb_to_hsv(*(last[row, col] / 255.0))
        assert sat > 0.3, (i, last[row, col])  # coloured, not the grey floor
        # lighting shifts the shade; the hue stays nearest the agent's own palette entry
        dist = [min(abs(h - hk), 1 - abs(h - hk)) for hk in hues]
        assert int(np.argmin(dist)) == i, (i, last[row, col], hues)
    with pytest.raises(InputError, match=r"record_every"):
        playback.render_execution(world, simulate(scn, scn.straight_line(), world=world),
                                tmp_path / "none.mp4")
    assert not (tmp_path / "none.mp4").exists()


def test_contact_rings_mark_each_event_where_and_when():
    """No GL needed: the rings follow execute's contact events and the simulated positions."""
    from conftest import scenario_dict

    from pdmsim.execute import simulate
    from pdmsim.scenario import Scenario

    scn = Scenario.from_dict(scenario_dict(obstacles=[]))  # a head-on swap
    ex = simulate(scn, scn.straight_line(), record_every=10)
    rings = playback.contact_rings(ex.world.model, ex)
    assert len(rings) == len(ex.frame_times)
    event = next(p for p in ex.pairs if p["kind"] == "agent_agent")
    t = ex.frame_times
    during = np.flatnonzero((t >= event["start_s"]) & (t <= event["end_s"]))
    before = np.flatnonzero(t < min(p["start_s"] for p in ex.pairs))
    assert len(during) and len(before)
    assert all(len(rings[f]) == 0 for f in before)
    for f in during:
        x, y, r, _ = rings[f][0]
        mid = ex.frame_xy[f].mean(axis=0)  # the two discs touch near their midpoint
        assert np.hypot(x - mid[0], y - mid[1]) < 0.02 and r == pytest.approx(1.2 * 0.05)
    after = np.flatnonzero(t > max(p["end_s"] for p in ex.pairs) + playback.CONTACT_HOLD_S)
    assert all(len(rings[f]) == 0 for f in after)


def test_rings_and_labels_are_drawn(model, gl_ok):
    xy = np.array([[[0.2, 0.3], [0.8, 0.7]]])
    ring = [np.array([[0.5, 0.5, 0.1, 0.1]])]
    plain = render.render_frames(model, qpos_of(xy), width=W, height=H)[0]
    marked = next(render.iter_frames(model, qpos_of(xy), width=W, height=H, rings=ring,
                                     labels=["t =   1.00 s"]))
    on_ring = pixel(0.6, 0.5)
    assert is_red(marked[on_ring]) and not is_red(plain[on_ring])
    corner = (slice(0, 6), slice(0, 6))
    assert marked[corner].mean() < 60 and plain[corner].mean() > 150  # the clock's dark box
    with pytest.raises(InputError, match="one entry per frame"):
        render.iter_frames(model, qpos_of(xy), rings=ring * 2)


def test_resampled_clock_starts_at_zero():
    times = -0.05 + 0.04 * np.arange(6)             # -0.05, -0.01, 0.03, ...
    xy = np.zeros((6, 1, 2))
    xy[:, 0, 0] = times                               # x moves with the clock
    t, q, p = playback.resample_from_zero(times, xy.reshape(6, 2), xy)
    assert t[0] == 0.0 and np.allclose(np.diff(t), 0.04) and t[-1] <= times[-1] + 1e-9
    assert np.allclose(p[:, 0, 0], t) and np.allclose(q[:, 0], t)  # linear in time
    same = playback.resample_from_zero(np.arange(3) * 0.1, xy[:3].reshape(3, 2), xy[:3])
    assert np.array_equal(same[0], np.arange(3) * 0.1)


def test_fitted_top_view_shows_the_walls(gl_ok):
    """The whole arena with its walls is in the frame, at a wide and at a tall aspect."""
    from conftest import scenario_dict

    from pdmsim.scenario import Scenario
    from pdmsim.world import build_world

    world = build_world(Scenario.from_dict(scenario_dict()))
    m = world.model
    walls = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"wall_{s}") for s in
             ("left", "right", "bottom", "top")]
    outer = max(abs(m.geom_pos[g][:2] - 0.5).max() + m.geom_size[g][:2].min() for g in walls)
    for w, h in ((160, 120), (120, 160)):
        fovy = render.arena_fovy(m, w, h)
        assert fovy * min(1, w / h) >= 2 * outer  # the shorter side spans the walls
        assert fovy * min(1, w / h) <= 2 * outer * 1.05
        q = world.initial_qpos()[None]
        frame = next(render.iter_frames(m, q, width=w, height=h, fit_arena=True))
        wall_rgb = np.round(m.geom_rgba[walls[0]][:3] * 255)
        # the wall band is in view on all four sides, and the border beyond it is floor
        mid_r, mid_c = h // 2, w // 2
        for line in (frame[mid_r, :], frame[:, mid_c]):
            dark = np.abs(line.astype(int) - wall_rgb).max(axis=1) < 40
            assert dark[: len(line) // 4].any() and dark[-len(line) // 4:].any()
            assert not dark[0] and not dark[-1]


def test_execution_video_overlays(gl_ok, tmp_path):
    """Starts ringed, goals crossed, the plan drawn pale, numbers on agents, a contact ring
    red inside a dark casing."""
    from conftest import scenario_dict

    from pdmsim.execute import simulate
    from pdmsim.palette import agent_color
    from pdmsim.scenario import Scenario
    from pdmsim.world import build_world

    agents = [{"start": [0.15 + 0.23 * k, 0.9], "goal": [0.15 + 0.23 * k, 0.6], "radius": 0.05,
               "vmax": 0.8} for k in range(3)]
    agents.append({"start": [0.2, 0.3], "goal": [0.8, 0.3], "radius": 0.05, "vmax": 0.8})
    scn = Scenario.from_dict(scenario_dict(agents=agents, obstacles=[
        {"center": [0.5, 0.3], "radius": 0.05}]))  # agent 3 drives into obstacle 0
    world = build_world(scn)
    ex = simulate(scn, scn.straight_line(), world=world, record_every=20)
    assert any(p["geoms"] == ["agent_3", "obstacle_0"] for p in ex.pairs)
    frames = list(playback.execution_frames(world, ex, width=320, height=320, plan=scn.straight_line()))
    bare = list(render.iter_frames(world.model, playback.resample_from_zero(
        ex.frame_times, ex.frames_qpos, ex.frame_xy)[1], width=320, height=320, fit_arena=True))
    span = render.arena_fovy(world.model, 320, 320)

    def px(x, y):
        return int(round(160 - (y - 0.5) * 320 / span)), int(round(160 + (x - 0.5) * 320 / span))

    first, last = frames[0], frames[-1]
    # start ring of agent 0 (left on the last frame): its colour on the rim, not on the bare frame
    blue = np.round(np.array(agent_color(0)[:3]) * 255)
    rim = px(0.15 + 0.05, 0.9)
    assert np.abs(last[rim].astype(int) - blue).max() < 70
    assert np.abs(bare[-1][rim].astype(int) - blue).max() >= 70
    # the plan of agent 0 is drawn pale on the first frame, where it has not been yet
    on_plan = px(0.15, 0.75)
    assert not np.array_equal(first[on_plan], bare[0][on_plan])
    # the number on agent 1 at its start: a white/dark text pixel at its centre
    centre = first[px(0.38, 0.9)].astype(int)
    assert centre.min() > 200 or centre.max() < 60
    # the contact ring around agent 3 has dark pixels beside red ones
    f = next(k for k, t in enumerate(playback.resample_from_zero(ex.frame_times, ex.frames_qpos,
                                                              ex.frame_xy)[0])
             if t > next(p["start_s"] for p in ex.pairs if p["geoms"][0] == "agent_3"))
    r0, c0 = px(*playback.resample_from_zero(ex.frame_times, ex.frames_qpos, ex.frame_xy)[2][f, 3])
    patch = frames[f][r0 - 16: r0 + 17, c0 - 16: c0 + 17].reshape(-1, 3).astype(int)
    assert (patch.max(axis=1) < 50).sum() > 5             # the dark casing
    assert ((patch[:, 0] > 200) & (patch[:, 1] < 40)).sum() > 5  # the red ring


MOVER_XML = """
<mujoco>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0.5 0.5 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="0.5 0.5 0" size="1 1 0.1" rgba="0.9 0.9 0.9 1"/>
    <camera name="top" pos="0.5 0.5 2" projection="orthographic" fovy="1"/>
    <geom name="obstacle_0" type="box" pos="0.7 0.5 0.05" size="0.15 0.03 0.05"
          euler="0 0 45" rgba="0.2 0.2 0.2 1"/>
    <body name="mover_1" mocap="true" pos="0.2 0.2 0.05">
      <geom name="obstacle_1" type="cylinder" size="0.06 0.05" rgba="0.1 0.6 0.1 1"/>
    </body>
    <body name="agent_0">
      <joint name="agent_0_x" type="slide" axis="1 0 0"/>
      <joint name="agent_0_y" type="slide" axis="0 1 0"/>
      <geom name="agent_0" type="cylinder" size="0.05 0.02" pos="0 0 0.03" rgba="0.1 0.2 0.9 1"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_movers_move_and_rings_find_box_and_mover_points(gl_ok):
    model = mujoco.MjModel.from_xml_string(MOVER_XML)
    scn = types.SimpleNamespace(n_movers=1, mover_ids=np.array([1]),
                                mover_centers=lambda t: np.stack(
                                    [np.stack([0.2 + 0.5 * np.asarray(t), np.full(len(t), 0.2)], 1)], 1))
    # (the three members of pdmsim.scenario.Scenario that mover_mocap reads)
    times = np.array([0.0, 1.0])
    mocap = playback.mover_mocap(model, scn, times)
    assert mocap.shape == (2, 1, 3) and np.allclose(mocap[:, 0], [[0.2, 0.2, 0.05], [0.7, 0.2, 0.05]])
    q = np.array([[0.2, 0.8], [0.2, 0.8]])
    frames = list(render.iter_frames(model, q, width=W, height=H, mocap=mocap))
    green = lambda px: int(px[1]) > int(px[0]) + 60 and int(px[1]) > int(px[2]) + 60  # noqa: E731
    assert green(frames[0][pixel(0.2, 0.2)]) and not green(frames[1][pixel(0.2, 0.2)])
    assert green(frames[1][pixel(0.7, 0.2)])
    # contact rings: towards the box's nearest point, and towards the mover where it is then
    ex = types.SimpleNamespace(pairs=[{"geoms": ["agent_0", "obstacle_0"], "start_s": 0.0, "end_s": 0.0},
                                      {"geoms": ["agent_0", "obstacle_1"], "start_s": 1.0, "end_s": 1.0}],
                               frame_times=times, frame_xy=np.array([[[0.5, 0.5]], [[0.7, 0.32]]]))
    rings = playback.contact_rings(model, ex, mocap=mocap)
    # frame 0: the agent at (0.5, 0.5); the box (centre (0.7, 0.5), turned 45 degrees) is
    # nearest at (0.579, 0.422), below-right: the ring sits on the agent's rim that way, not
    # towards the box's centre (which would leave y at 0.5)
    x, y, r, _ = rings[0][0]
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    qx, qy = -0.2 * c, 0.03                     # (p - centre) in the box's frame, y clamped
    d = np.array([0.7 + c * qx - s * qy, 0.5 + s * qx + c * qy]) - 0.5
    assert np.allclose([x, y], 0.5 + 0.05 * d / np.linalg.norm(d), atol=1e-3)
    assert r == pytest.approx(1.2 * 0.05)
    # frame 1: the mover is at (0.7, 0.2), straight below the agent: the ring is below it
    x, y, _, _ = [ring for ring in rings[1] if ring[1] < 0.32][0]
    assert x == pytest.approx(0.7, abs=1e-9) and y == pytest.approx(0.32 - 0.05)
    assert playback.mover_mocap(model, None, times) is None
