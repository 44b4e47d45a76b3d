"""The MuJoCo world: names, collision filtering, wall placement, clearance reporting, layout."""
import itertools

import mujoco
import numpy as np
import pytest

from controllers.tracker import force_limit
from pdmsim.scenario import Scenario
from pdmsim.world import (CLEARANCE_MARGIN, KIND_AGENT, KIND_OBSTACLE, KIND_OTHER, KIND_WALL,
                          WALL_SIDES, agent_color, agent_mass, build_world)


def make_scenario(starts, goals=None, r=0.025, vmax=1.0, obstacles=(), orad=(), ws=((0, 0), (1, 1))):
    starts = np.array(starts, float)
    n = len(starts)
    return Scenario(name="w", family="test", workspace=np.array(ws, float), horizon=11, dt=0.1,
                    starts=starts, goals=starts.copy() if goals is None else np.array(goals, float),
                    radii=np.broadcast_to(np.asarray(r, float), (n,)).copy(), vmax=np.full(n, vmax),
                    obstacle_centers=np.array(obstacles, float).reshape(-1, 2),
                    obstacle_radii=np.array(orad, float))


@pytest.fixture(scope="module")
def world():
    scn = make_scenario([[0.2, 0.2], [0.5, 0.5], [0.8, 0.2]], [[0.8, 0.8], [0.2, 0.8], [0.5, 0.2]],
                        r=[0.025, 0.03, 0.02], obstacles=[[0.5, 0.8], [0.3, 0.6]], orad=[0.06, 0.04])
    return build_world(scn)


def contacts_at(world, xy):
    """MuJoCo's contacts [(name_a, name_b, dist)] with the agents placed at xy (N, 2)."""
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[world.qadr] = xy
    mujoco.mj_forward(m, d)
    return [(world.geom_name(c.geom1), world.geom_name(c.geom2), float(c.dist)) for c in d.contact]


def test_named_elements_exist(world):
    m = world.model
    obj = mujoco.mjtObj
    for i in range(3):
        for kind, name in [(obj.mjOBJ_BODY, f"agent_{i}"), (obj.mjOBJ_GEOM, f"agent_{i}"),
                           (obj.mjOBJ_JOINT, f"agent_{i}_x"), (obj.mjOBJ_JOINT, f"agent_{i}_y"),
                           (obj.mjOBJ_ACTUATOR, f"agent_{i}_fx"), (obj.mjOBJ_ACTUATOR, f"agent_{i}_fy"),
                           (obj.mjOBJ_GEOM, f"start_{i}"), (obj.mjOBJ_GEOM, f"goal_{i}")]:
            assert mujoco.mj_name2id(m, kind, name) >= 0, name
    for name in ["obstacle_0", "obstacle_1", "floor"] + [f"wall_{s}" for s in WALL_SIDES]:
        assert mujoco.mj_name2id(m, obj.mjOBJ_GEOM, name) >= 0, name
    assert mujoco.mj_name2id(m, obj.mjOBJ_GEOM, "obstacle_2") < 0


def test_cameras(world):
    m = world.model
    top = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    tilted = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "tilted")
    assert top >= 0 and tilted >= 0
    assert m.cam_projection[top] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC
    assert m.cam_projection[tilted] == mujoco.mjtProjection.mjPROJ_PERSPECTIVE
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    look = -d.cam_xmat.reshape(-1, 3, 3)[:, :, 2]  # cameras look along their -z axis
    np.testing.assert_allclose(look[top], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(d.cam_xpos[top][:2], [0.5, 0.5])
    assert m.cam_fovy[top] >= 1.0  # orthographic extent [m] covers the 1 m workspace
    assert np.degrees(np.arccos(-look[tilted][2])) == pytest.approx(45.0)


def test_collision_filter_allows_exactly_agent_pairs(world):
    m = world.model
    kind = world.geom_kind
    for g1, g2 in itertools.combinations(range(m.ngeom), 2):
        collide = bool((m.geom_contype[g1] & m.geom_conaffinity[g2])
                       | (m.geom_contype[g2] & m.geom_conaffinity[g1]))
        k = (kind[g1], kind[g2])
        expected = KIND_AGENT in k and KIND_OTHER not in k  # agent with agent, obstacle or wall
        assert collide == expected, (world.geom_name(g1), world.geom_name(g2))
    names = {world.geom_name(g) for g in np.flatnonzero(kind == KIND_OTHER)}
    assert {"floor", "start_0", "goal_2"} <= names


def test_markers_and_floor_never_reported(world):
    # agents sitting exactly on their start and goal markers, on the floor
    scn = world.scenario
    for xy in (scn.starts, scn.goals):
        for a, b, _ in contacts_at(world, xy):
            assert not any(s.startswith(("start_", "goal_", "floor")) for s in (a, b)), (a, b)


def test_marker_colours_match_agents(world):
    m = world.model
    for i in range(3):
        agent = m.geom_rgba[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"agent_{i}")]
        goal = m.geom_rgba[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"goal_{i}")]
        np.testing.assert_allclose(agent[:3], agent_color(i)[:3], atol=1e-6)
        np.testing.assert_allclose(goal[:3], agent[:3], atol=1e-6)


def test_agent_color_fixed_and_distinct():
    cols = np.array([agent_color(i) for i in range(64)])
    assert cols.shape == (64, 4) and np.all((0 <= cols) & (cols <= 1))
    assert agent_color(5) == agent_color(5)
    dist = np.linalg.norm(cols[:, None, :3] - cols[None, :, :3], axis=-1)
    assert dist[np.triu_indices(64, 1)].min() > 0.01


def test_layout_and_limits(world):
    m = world.model
    n = 3
    assert world.contiguous
    np.testing.assert_array_equal(world.qadr.ravel(), np.arange(2 * n))
    assert m.nq == m.nv == m.nu == 2 * n
    np.testing.assert_allclose(world.mass, agent_mass([0.025, 0.03, 0.02]))
    assert world.mass[0] == pytest.approx(1.0)
    body = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"agent_{i}") for i in range(n)]
    np.testing.assert_allclose(m.body_mass[body], world.mass)
    flim = force_limit(world.mass, world.scenario.vmax, amax=world.scenario.amax)
    np.testing.assert_allclose(m.actuator_forcerange[world.actuator.ravel()],
                               np.repeat(np.stack([-flim, flim], 1), 2, axis=0))
    assert np.all(m.actuator_forcelimited[world.actuator.ravel()])
    np.testing.assert_allclose(m.actuator_biasprm[world.actuator.ravel(), :3], 0.0)  # a plain motor
    np.testing.assert_allclose(m.dof_damping, 0.0)
    np.testing.assert_allclose(world.agent_xy(world.initial_qpos()), world.scenario.starts)


def test_walls_sit_on_the_border():
    world = build_world(make_scenario([[0.5, 0.5]]))
    for x, expect in [(0.025, 0.0), (0.026, 0.001), (0.0249, -0.0001)]:
        hits = [dd for a, b, dd in contacts_at(world, [[x, 0.5]]) if "wall_left" in (a, b)]
        assert hits and min(hits) == pytest.approx(expect, abs=1e-9)
    hits = [dd for a, b, dd in contacts_at(world, [[0.5, 0.975]]) if "wall_top" in (a, b)]
    assert min(hits) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("sep,reported", [(0.045, True), (0.0001, True), (-0.0001, True),
                                          (0.055, False)])
def test_clearance_reported_within_margin(sep, reported):
    """Agent pairs and agent-obstacle pairs closer than CLEARANCE_MARGIN come with their distance."""
    assert 0.045 < CLEARANCE_MARGIN < 0.055
    world = build_world(make_scenario([[0.2, 0.2], [0.5, 0.2]], obstacles=[[0.5, 0.7]], orad=[0.06]))
    u = np.array([np.cos(0.7), np.sin(0.7)])
    xy = [[0.2, 0.2], np.array([0.2, 0.2]) + (0.05 + sep) * u]
    aa = [dd for a, b, dd in contacts_at(world, xy) if {a, b} == {"agent_0", "agent_1"}]
    xy = [np.array([0.5, 0.7]) + (0.085 + sep) * u, [0.8, 0.2]]
    ao = [dd for a, b, dd in contacts_at(world, xy) if {a, b} == {"agent_0", "obstacle_0"}]
    for hits in (aa, ao):
        assert bool(hits) == reported
        if reported:  # exact to 1e-7 m, penetration included (the tightened CCD tolerance)
            assert min(hits) == pytest.approx(sep, abs=1e-7)


def test_no_force_inside_the_gap():
    """Agents 1 mm apart stay put: the gap reports them but makes no force."""
    world = build_world(make_scenario([[0.3, 0.5], [0.351, 0.5]]))
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = world.initial_qpos()
    for _ in range(50):
        mujoco.mj_step(m, d)
    assert d.ncon == 1 and d.contact.exclude[0] == 1
    np.testing.assert_allclose(world.agent_xy(d.qpos), world.scenario.starts, atol=1e-12)


def test_boxes_and_movers_are_geoms_named_by_their_file_index():
    """A rotated box is a box geom with that rotation; a moving cylinder is the geom of a mocap
    body (no joint: qpos stays the agents' block); both collide with agents only, and the
    clearance MuJoCo reports to the box is the signed distance to the rotated rectangle."""
    from pdmsim.geometry import box_signed_distance

    base = make_scenario([[0.2, 0.2]], r=0.025)
    scn = Scenario(**{**base.__dict__, "obstacle_centers": np.array([[0.8, 0.8]]), "obstacle_radii": np.array([0.05]),
                      "boxes": np.array([[0.5, 0.5, 0.2, 0.1, 0.5]]), "mover_radii": np.array([0.04]),
                      "mover_paths": (np.array([[0.0, 0.2, 0.8], [1.0, 0.4, 0.8]]),),
                      "cylinder_ids": np.array([2]), "box_ids": np.array([0]), "mover_ids": np.array([1])})
    w = build_world(scn)
    m = w.model
    g = [m.geom(f"obstacle_{k}") for k in range(3)]
    assert [x.type[0] for x in g] == [mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER,
                                      mujoco.mjtGeom.mjGEOM_CYLINDER]
    np.testing.assert_allclose(g[0].size[:2], [0.1, 0.05])
    np.testing.assert_allclose(m.geom_pos[g[2].id][:2], [0.8, 0.8])
    assert np.all(w.geom_kind[w.obstacle_geom] == KIND_OBSTACLE)
    assert w.obstacle_geom.tolist() == [x.id for x in g]
    assert m.nmocap == 1 and w.mover_mocap.tolist() == [0] and m.nq == 2 and w.contiguous
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.geom_xpos[g[1].id][:2], [0.2, 0.8])   # the mover at its start
    np.testing.assert_allclose(d.geom_xmat[g[0].id].reshape(3, 3)[:2, 0], [np.cos(0.5), np.sin(0.5)], atol=1e-12)
    for xy in ([0.5, 0.62], [0.64, 0.5], [0.42, 0.40]):   # outside the box, within the gap
        near = [c for c in contacts_at(w, np.array([xy])) if "obstacle_0" in c[:2]]
        assert len(near) >= 1
        expect = float(box_signed_distance(np.array(xy), scn.boxes)[0]) - 0.025
        assert min(c[2] for c in near) == pytest.approx(expect, abs=1e-6)


def test_the_world_carries_every_number_exactly():
    # a radius, a position and a speed that need all 17 digits reach the compiled model unrounded
    r, x, v = 0.1 / 3, 0.2 + 1e-16 * 7, 0.7 / 3
    scn = make_scenario([[x, 0.5], [0.5, 0.5]], r=[r, 0.025], vmax=v, obstacles=[[0.8, 0.8]], orad=[2 / 30])
    w = build_world(scn)
    m = w.model
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "agent_0")
    assert m.geom_size[g][0] == r
    assert m.geom_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "start_0")][0] == x
    assert m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "obstacle_0")][0] == 2 / 30
    flim = force_limit(w.mass, scn.vmax, amax=scn.amax)
    assert m.actuator_forcerange[w.actuator[0, 0], 1] == flim[0]


def test_agents_collide_as_spheres_at_the_obstacles_mid_height_and_are_drawn_as_cylinders():
    # The collision geom agent_i is a sphere of the agent's radius at the obstacles' and walls'
    # mid-height; the drawn cylinder agent_i_visual carries the mass and collides with nothing.
    scn = make_scenario([[0.2, 0.2], [0.5, 0.2]], r=[0.02, 0.03], obstacles=[[0.5, 0.7]], orad=[0.06])
    world = build_world(scn)
    m = world.model
    obstacle = world.obstacle_geom[0]
    for i in range(2):
        g = world.agent_geom[i]
        vis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"agent_{i}_visual")
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_size[g][0] == scn.radii[i]
        assert m.geom_type[vis] == mujoco.mjtGeom.mjGEOM_CYLINDER and m.geom_size[vis][0] == scn.radii[i]
        assert m.geom_contype[vis] == 0 and m.geom_conaffinity[vis] == 0
        assert m.body_mass[m.geom_bodyid[g]] == pytest.approx(agent_mass(scn.radii)[i], rel=1e-12)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        assert d.geom_xpos[g][2] == pytest.approx(d.geom_xpos[obstacle][2], abs=1e-12)
    # the distance MuJoCo reports is the planar one, penetrations included, to round-off
    u = np.array([np.cos(0.3), np.sin(0.3)])
    for sep in (0.01, 0.0, -0.004):
        xy = [[0.2, 0.2], np.array([0.2, 0.2]) + (0.05 + sep) * u]
        assert [dd for a, b, dd in contacts_at(world, xy) if {a, b} == {"agent_0", "agent_1"}] == \
            [pytest.approx(sep, abs=1e-12)]
        xy = [np.array([0.5, 0.7]) + (0.08 + sep) * u, [0.8, 0.2]]
        assert [dd for a, b, dd in contacts_at(world, xy) if {a, b} == {"agent_0", "obstacle_0"}] == \
            [pytest.approx(sep, abs=1e-12)]


def test_every_pair_within_the_gap_is_reported_with_static_geoms_in_bodies_of_their_own():
    """Obstacles and walls are each the one geom of a static body and the world body holds
    nothing that collides (so the broadphase pairs each agent only with what is near it); no
    pair closer than CLEARANCE_MARGIN is lost: at three waypoints of a dense instance's
    straight line (overlaps included), MuJoCo's pairs and distances are the brute-force ones."""
    from pdmsim.generators import generate

    scn = generate("agent-dense", seed=2, n_agents=64, n_obstacles=25)
    w = build_world(scn)
    m = w.model
    body = m.geom_bodyid
    assert not any(m.geom_contype[g] or m.geom_conaffinity[g] for g in np.flatnonzero(body == 0))
    for g in [*w.obstacle_geom, *w.wall_geom]:
        assert body[g] != 0 and m.body_geomnum[body[g]] == 1 and m.body_weldid[body[g]] == 0
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    (x0, y0), (x1, y1) = scn.workspace
    X = scn.straight_line()
    i, j = np.triu_indices(scn.n_agents, 1)
    deepest = np.inf
    for h in (0, scn.horizon // 3, scn.horizon // 2):
        q = X[:, h]
        brute = {}
        dij = np.linalg.norm(q[i] - q[j], axis=1) - scn.radii[i] - scn.radii[j]
        brute.update({(f"agent_{a}", f"agent_{b}"): dd for a, b, dd in zip(i, j, dij)})
        dob = np.linalg.norm(q[:, None] - scn.obstacle_centers, axis=-1) - scn.obstacle_radii - scn.radii[:, None]
        brute.update({(f"agent_{a}", f"obstacle_{k}"): dob[a, k] for a, k in np.ndindex(dob.shape)})
        walls = np.stack([q[:, 0] - x0, x1 - q[:, 0], q[:, 1] - y0, y1 - q[:, 1]], 1) - scn.radii[:, None]
        brute.update({(f"agent_{a}", f"wall_{s}"): walls[a, k] for a, k in np.ndindex(walls.shape)
                      for s in [WALL_SIDES[k]]})
        seen = {}
        for a, b, dd in contacts_at(w, q):
            key = (a, b) if a.startswith("agent") and (not b.startswith("agent") or int(a[6:]) < int(b[6:])) else (b, a)
            seen[key] = min(dd, seen.get(key, np.inf))
        near = {k for k, dd in brute.items() if dd < CLEARANCE_MARGIN - 1e-6}
        assert near <= set(seen), sorted(near - set(seen))[:5]
        assert all(brute[k] < CLEARANCE_MARGIN + 1e-6 for k in seen)
        # distances equal, but for a sphere whose centre is inside a cylinder or box (MuJoCo
        # then measures to the nearer cap or face, not the planar depth)
        bad = {k: (seen[k], brute[k]) for k in seen if abs(seen[k] - brute[k]) >= 1e-9
               and (k[1].startswith("agent") or brute[k] > -scn.radii[int(k[0][6:])])}
        assert not bad, bad
        deepest = min(deepest, *seen.values())
    assert deepest < 0  # the straight line overlaps: the test sees penetrations too
