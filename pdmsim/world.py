"""The MuJoCo world of a scenario, built with dm_control's ``mjcf``: ``build_world(scn) -> World``.

What is in it (names are the contract with ``execute.py`` and ``render.py``):

- ``agent_{i}``: a body with two geoms. What is drawn is the cylinder ``agent_{i}_visual``
  (the disc robot, radius r_i, height ``AGENT_HEIGHT_RADII`` x the largest radius, and the
  body's mass). What collides is the sphere ``agent_{i}`` of radius r_i centred at the
  obstacles' and walls' mid-height (in geom group ``COLLISION_GROUP``, not drawn): every
  obstacle and wall is a vertical prism from the floor to ``OBSTACLE_HEIGHT_RADII`` x the
  largest radius, which spans every sphere from its bottom to its top, so the distance MuJoCo measures between two agents, an agent and a cylinder or an
  agent and a box is the planar distance of the discs, the referee's, and every pair is one of
  MuJoCo's analytic sphere colliders (sphere-sphere, sphere-cylinder, sphere-box) rather than
  the general convex one. Contacts name the sphere ``agent_{i}``. The body has
  slide joints ``agent_{i}_x``, ``agent_{i}_y`` and force actuators ``agent_{i}_fx``,
  ``agent_{i}_fy``: force = ctrl + biasprm[1] q + biasprm[2] qdot (built with a zero bias: a
  plain motor; ``pdmsim.execute`` puts the tracker's -kp, -kd there for its run, so MuJoCo
  computes the state feedback itself), clamped to forcerange = the tracker's force limit
  (:func:`controllers.tracker.force_limit`, from the mass, vmax and amax).
  The body floats ``LIFT`` above the floor; it has no z or rotational freedom, so gravity does
  nothing and is switched off.
- ``obstacle_{k}``: obstacle k of the scenario file (the referee's numbering,
  ``Scenario.obstacle_ids``), ``OBSTACLE_HEIGHT_RADII`` agent radii tall: a static cylinder
  or a box (its rectangle rotated about z), the one geom of the static body ``obstacle_{k}``
  at the world origin (the geom carries the position), or a moving cylinder: the geom of the mocap body
  ``mover_{k}``, which ``pdmsim.execute`` moves along its path every step (a mocap body has
  no degrees of freedom, so qpos stays the agents' (N, 2) block).
- ``wall_{left,right,bottom,top}``: boxes just outside the workspace border, each the one
  geom of a static body of its name: their inner faces
  lie on the border, so a disc touching the border touches the wall.
- ``floor``: a plane; ``start_{i}``, ``goal_{i}``: flat marker discs in the agent's colour.
- cameras ``top`` (orthographic, straight down, framing the workspace) and ``tilted``
  (perspective, 45 degrees down from the -y side).

Collision filtering (contype / conaffinity bits): agents are 1/1, obstacles (moving ones
too) and walls 0/1, the
floor and markers 0/0. A pair collides when ``(ct1 & ca2) | (ct2 & ca1)``, so exactly
agent-agent, agent-obstacle and agent-wall pairs are tested; nothing touches the floor and the
static geoms never meet each other.

Bodies for the broadphase: MuJoCo's broadphase pairs *bodies* by their bounding boxes, then
tests the geoms of each pair. Every static obstacle and every wall is therefore the one geom
of its own static body (``obstacle_{k}``, ``wall_{side}``; no joint, so it is welded to the
world and qpos stays the agents' block), and the world body keeps only what never collides
(floor, markers). Were they geoms of the world body, whose box spans the arena, every agent
would be paired with it at every step and MuJoCo would walk the tree of all its geoms for
each. As it is, an agent is paired only with the agents, obstacles and walls near it, and
every colliding body has one or two geoms, so the midphase (a tree search among the geoms of
a body pair) is switched off: it only prunes geom pairs, and the contacts it finds, their
order included, are the same.

Clearance is measured by MuJoCo itself. In MuJoCo 4 a geom's ``margin`` inflates it (contact
force starts at dist < margin) and its ``gap`` is a detection-only buffer: a pair whose
surfaces are closer than the sum of the two gaps is reported as a contact with its signed
distance ``dist`` but excluded from the solver (``exclude = 1``, no force). Every collidable
geom gets ``margin = 0`` and ``gap = CLEARANCE_MARGIN / 2``, so every agent pair,
agent-obstacle and agent-wall pair closer than ``CLEARANCE_MARGIN`` is reported, and contact
force starts exactly at touching. (``mj_geomDistance`` would be the alternative; the gap costs
nothing beyond the collision pass the step runs anyway, whereas calling ``mj_geomDistance``
from Python for every near pair every step would dominate the step time.)
The convex (GJK/EPA) tolerance is tightened to ``CCD_TOLERANCE`` for any pair that would
need it (with MuJoCo's default 1e-6 the penetration depth between two equal-height cylinders
is off by up to 0.4 mm); the agents' spheres use analytic colliders, exact to round-off.

Contacts are stiffer than MuJoCo's default (solref time constant 5 ms instead of 20 ms, the
stiffest MuJoCo allows at this step is 2 h = 4 ms): an agent pressed by its full motor force
(up to ~190 m/s^2 at vmax = 0.5 m/s without amax, 3 m/s^2 with the generators' amax) then
sinks ~16x less deep into what it hits, and the walls
(``WALL_THICKNESS_RADII`` agent radii thick) hold even a plan that drives through them.

Timestep ``TIMESTEP = 2 ms`` (semi-implicit Euler): the tracker's gains put its closed loop
at omega h = 0.2, well inside the stability limit (~2); the contact time constant is 2.5 steps
(MuJoCo's floor is 2); an agent at 1 m/s moves 2 mm per step (under a tenth of a 25 mm radius,
so no contact is stepped over); and one simulated second costs 500 Python-loop steps rather
than 2000 at 0.5 ms, which is what keeps 64 agents faster than real time.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from dm_control import mjcf

from controllers.tracker import force_limit
from .palette import agent_color  # noqa: F401  (re-exported: the world paints agents with it)
from .scenario import Scenario

TIMESTEP = 0.002                 # s
CLEARANCE_MARGIN = 0.05          # m: pairs closer than this are reported with their distance
CCD_TOLERANCE = 1e-10            # see the module docstring
CCD_ITERATIONS = 200
MAX_ORTHO_FOVY = 179.0           # MuJoCo's bound on a camera's fovy (degrees, or metres when orthographic)
LIFT = 0.001                     # m: agents float this far above the floor (no contact anyway)
AGENT_HEIGHT_RADII = 2.5         # drawn agent height in (largest) agent radii
OBSTACLE_HEIGHT_RADII = 4.0      # obstacle height in (largest) agent radii
WALL_THICKNESS_RADII = 4.0       # wall thickness in (largest) agent radii (no tunnelling)
CONTACT_SOLREF = (2.5 * TIMESTEP, 1.0)  # (time constant [s], damping ratio): module docstring
REFERENCE_RADIUS = 0.025         # m: an agent of this radius weighs REFERENCE_MASS
REFERENCE_MASS = 1.0             # kg
MARKER_HALF_HEIGHT = 0.0005      # m
WALL_SIDES = ("left", "right", "bottom", "top")
COLLISION_GROUP = 3              # geom group of the agents' collision spheres (MuJoCo draws groups 0-2)

# geom kinds in World.geom_kind
KIND_OTHER, KIND_AGENT, KIND_OBSTACLE, KIND_WALL = -1, 0, 1, 2



def agent_mass(radii: np.ndarray) -> np.ndarray:
    """(N,) agent masses [kg]: constant areal density, REFERENCE_MASS at REFERENCE_RADIUS."""
    return REFERENCE_MASS * (np.asarray(radii, dtype=float) / REFERENCE_RADIUS) ** 2


@dataclass(eq=False)
class World:
    """A scenario's MJCF model, its compiled ``MjModel`` and the index maps execution needs.

    Index arrays (ids into the compiled model):

    - ``qadr`` (N, 2) qpos addresses of the x and y slide joints; ``dofadr`` (N, 2) their dofs;
      ``actuator`` (N, 2) the fx, fy motors. They are laid out contiguously
      (``qadr == arange(2N).reshape(N, 2)``, the same for dofs and actuators), so
      ``data.qpos.reshape(N, 2)`` is a view of all agent positions (``contiguous`` says so).
    - ``agent_geom`` (N,), ``obstacle_geom`` (M_all,) by the file's obstacle index,
      ``wall_geom`` (4,) in ``WALL_SIDES`` order; ``mover_mocap`` (Mm,) the mocap index of
      each moving cylinder (``data.mocap_pos[mover_mocap[m]]``, m in ``Scenario.mover_ids`` order);
      ``geom_kind`` (ngeom,) one of KIND_AGENT / KIND_OBSTACLE / KIND_WALL / KIND_OTHER.
    - ``mass`` (N,) kg, ``force_limit`` (N,) N per axis (the actuators' forcerange).

    Agent bodies sit at the world origin (in x, y), so ``qpos[qadr[i]]`` is agent i's world
    position [m] and ``qvel[dofadr[i]]`` its velocity [m/s].
    """

    scenario: Scenario
    mjcf_model: mjcf.RootElement
    mass: np.ndarray
    force_limit: np.ndarray
    _model: mujoco.MjModel | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ compiled model
    @property
    def model(self) -> mujoco.MjModel:
        """The compiled model (compiled on first use, then cached)."""
        if self._model is None:
            self.compile()
        return self._model

    def compile(self) -> mujoco.MjModel:
        """Compile the MJCF model (again) and rebuild the index maps."""
        xml = self.mjcf_model.to_xml_string()
        self._model = mujoco.MjModel.from_xml_string(xml, assets=self.mjcf_model.get_assets())
        self._index(self._model)
        return self._model

    def _index(self, m: mujoco.MjModel) -> None:
        scn = self.scenario
        n, k = scn.n_agents, scn.n_all_obstacles

        def ids(obj, names):
            out = np.array([mujoco.mj_name2id(m, obj, s) for s in names], dtype=np.int64)
            assert np.all(out >= 0), names
            return out

        jnt = ids(mujoco.mjtObj.mjOBJ_JOINT, [f"agent_{i}_{a}" for i in range(n) for a in "xy"])
        self.qadr = m.jnt_qposadr[jnt].reshape(n, 2)
        self.dofadr = m.jnt_dofadr[jnt].reshape(n, 2)
        self.actuator = ids(mujoco.mjtObj.mjOBJ_ACTUATOR,
                            [f"agent_{i}_f{a}" for i in range(n) for a in "xy"]).reshape(n, 2)
        g = mujoco.mjtObj.mjOBJ_GEOM
        self.agent_geom = ids(g, [f"agent_{i}" for i in range(n)])
        self.obstacle_geom = ids(g, [f"obstacle_{j}" for j in range(k)])
        self.wall_geom = ids(g, [f"wall_{s}" for s in WALL_SIDES])
        bodies = ids(mujoco.mjtObj.mjOBJ_BODY, [f"mover_{j}" for j in scn.mover_ids])
        self.mover_mocap = m.body_mocapid[bodies].astype(np.int64)
        kind = np.full(m.ngeom, KIND_OTHER, dtype=np.int64)
        kind[self.agent_geom] = KIND_AGENT
        kind[self.obstacle_geom] = KIND_OBSTACLE
        kind[self.wall_geom] = KIND_WALL
        self.geom_kind = kind
        flat = np.arange(2 * n)
        self.contiguous = bool(np.array_equal(self.qadr.ravel(), flat)
                               and np.array_equal(self.dofadr.ravel(), flat)
                               and np.array_equal(self.actuator.ravel(), flat)
                               and m.nq == 2 * n and m.nv == 2 * n and m.nu == 2 * n)

    def geom_name(self, gid: int) -> str:
        return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, int(gid))

    def initial_qpos(self) -> np.ndarray:
        """(nq,) qpos with every agent at its start."""
        q = np.zeros(self.model.nq)
        q[self.qadr] = self.scenario.starts
        return q

    def agent_xy(self, qpos: np.ndarray) -> np.ndarray:
        """Agent positions (..., N, 2) [m] from qpos (..., nq)."""
        return np.asarray(qpos)[..., self.qadr]


def build_world(scn: Scenario, fmax: np.ndarray | float | None = None) -> World:
    """Build (and compile) the MuJoCo world of ``scn``.

    ``fmax``: per-axis force limit [N], scalar or (N,); default
    ``controllers.tracker.force_limit(mass, vmax, amax=amax)``, enough for the tracker to
    follow any plan that keeps the agent's limits (realistic where the agent carries amax).
    """
    n = scn.n_agents
    mass = agent_mass(scn.radii)
    flim = force_limit(mass, scn.vmax, amax=scn.amax) if fmax is None else np.broadcast_to(
        np.asarray(fmax, dtype=float), (n,)).copy()
    (xmin, ymin), (xmax, ymax) = scn.workspace
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    w, h = xmax - xmin, ymax - ymin
    rmax = float(scn.radii.max())

    root = mjcf.RootElement(model=scn.name or "pdmsim")
    root.compiler.angle = "radian"
    root.option.timestep = TIMESTEP
    root.option.gravity = [0.0, 0.0, 0.0]
    root.option.ccd_tolerance = CCD_TOLERANCE
    root.option.ccd_iterations = CCD_ITERATIONS
    root.option.flag.midphase = "disable"  # every colliding body has one or two geoms: module docstring
    # off-screen buffer large enough for 1080p video; the renderer picks its own size within it
    vis_global = getattr(root.visual, "global")  # 'global' is a Python keyword
    vis_global.offwidth, vis_global.offheight = 1920, 1080
    # soft, not saturating: the top camera looks straight along the light onto flat faces
    root.visual.headlight.ambient = [0.35, 0.35, 0.35]
    root.visual.headlight.diffuse = [0.25, 0.25, 0.25]
    root.visual.headlight.specular = [0.0, 0.0, 0.0]
    root.asset.add("texture", name="sky", type="skybox", builtin="gradient", width=256, height=256,
                   rgb1=[0.85, 0.9, 0.97], rgb2=[0.55, 0.62, 0.72])
    root.asset.add("texture", name="grid", type="2d", builtin="checker", width=512, height=512,
                   rgb1=[0.93, 0.93, 0.93], rgb2=[0.86, 0.86, 0.86])
    root.asset.add("material", name="floor", texture="grid",
                   texrepeat=[max(w, h) / 0.1, max(w, h) / 0.1], reflectance=0.0)
    root.default.geom.contype = 0
    root.default.geom.conaffinity = 0
    root.default.geom.solref = list(CONTACT_SOLREF)

    wb = root.worldbody
    wb.add("light", name="sun", pos=[cx, cy, 3 * max(w, h)], dir=[0.3, 0.4, -1], directional=True,
           diffuse=[0.45, 0.45, 0.45], specular=[0.1, 0.1, 0.1], castshadow=False)  # shadows cost 6x per frame on llvmpipe
    wb.add("geom", name="floor", type="plane", pos=[cx, cy, 0], size=[w, h, 0.1],
           material="floor")
    _cameras(wb, cx, cy, w, h)
    _walls(wb, scn.workspace, WALL_THICKNESS_RADII * rmax, OBSTACLE_HEIGHT_RADII * rmax)
    _obstacles(wb, scn, OBSTACLE_HEIGHT_RADII * rmax / 2)
    for i in range(n):
        _markers(wb, i, scn.starts[i], scn.goals[i], scn.radii[i])
    for i in range(n):  # agents last and in order: qpos, qvel and ctrl are then (N, 2) blocks
        _agent(root, i, scn.radii[i], AGENT_HEIGHT_RADII * rmax / 2, mass[i], flim[i],
               contact_z=OBSTACLE_HEIGHT_RADII * rmax / 2)

    world = World(scenario=scn, mjcf_model=root, mass=mass, force_limit=flim)
    world.compile()
    return world


# ---------------------------------------------------------------------------- parts


def _agent(root, i: int, r: float, hz: float, m: float, fmax: float, contact_z: float) -> None:
    """Agent i's body at height LIFT + hz: what is seen, the cylinder ``agent_{i}_visual`` (radius
    r, half height hz, the mass m); what collides, the sphere ``agent_{i}`` of radius r centred at
    ``contact_z`` [m], the obstacles' and walls' mid-height (massless, in the hidden geom group)."""
    body = root.worldbody.add("body", name=f"agent_{i}", pos=[0, 0, LIFT + hz])
    body.add("joint", name=f"agent_{i}_x", type="slide", axis=[1, 0, 0], damping=0.0)
    body.add("joint", name=f"agent_{i}_y", type="slide", axis=[0, 1, 0], damping=0.0)
    # joint damping 0: the tracker is the only damping, so its feedforward is exact
    body.add("geom", name=f"agent_{i}_visual", type="cylinder", size=[r, hz], mass=m,
             rgba=list(agent_color(i)))
    body.add("geom", name=f"agent_{i}", type="sphere", size=[r], pos=[0, 0, contact_z - LIFT - hz], mass=0.0,
             group=COLLISION_GROUP, contype=1, conaffinity=1, margin=0.0, gap=CLEARANCE_MARGIN / 2,
             rgba=list(agent_color(i)))
    for a in "xy":
        root.actuator.add("general", name=f"agent_{i}_f{a}", joint=f"agent_{i}_{a}", gear=[1],
                          gainprm=[1], biastype="affine", biasprm=[0, 0, 0], ctrllimited=False,
                          forcelimited=True, forcerange=[-fmax, fmax])


OBSTACLE_RGBA = [0.35, 0.37, 0.42, 1.0]
MOVER_RGBA = [0.62, 0.42, 0.22, 1.0]


def _obstacles(wb, scn: Scenario, hz: float) -> None:
    """Every obstacle as ``obstacle_{file index}``: static cylinders and boxes in the world
    body, moving cylinders as geoms of mocap bodies ``mover_{file index}`` at their start."""
    solid = dict(conaffinity=1, margin=0.0, gap=CLEARANCE_MARGIN / 2)
    for k, c, r in zip(scn.cylinder_ids, scn.obstacle_centers, scn.obstacle_radii):
        wb.add("body", name=f"obstacle_{k}").add(
            "geom", name=f"obstacle_{k}", type="cylinder", size=[r, hz], pos=[c[0], c[1], hz],
            rgba=OBSTACLE_RGBA, **solid)
    for k, (cx, cy, w, h, a) in zip(scn.box_ids, scn.boxes):
        wb.add("body", name=f"obstacle_{k}").add(
            "geom", name=f"obstacle_{k}", type="box", size=[w / 2, h / 2, hz], pos=[cx, cy, hz],
            euler=[0.0, 0.0, a], rgba=OBSTACLE_RGBA, **solid)
    for k, r, path in zip(scn.mover_ids, scn.mover_radii, scn.mover_paths):
        body = wb.add("body", name=f"mover_{k}", mocap=True, pos=[path[0, 1], path[0, 2], hz])
        body.add("geom", name=f"obstacle_{k}", type="cylinder", size=[r, hz], rgba=MOVER_RGBA, **solid)


def _markers(wb, i: int, start, goal, r: float) -> None:
    z = MARKER_HALF_HEIGHT
    wb.add("geom", name=f"start_{i}", type="cylinder", size=[r, z], pos=[start[0], start[1], z],
           rgba=list(agent_color(i, 0.15)))
    # the goal is a little wider and stronger: an agent sitting on it leaves a coloured rim
    wb.add("geom", name=f"goal_{i}", type="cylinder", size=[1.25 * r, z],
           pos=[goal[0], goal[1], z], rgba=list(agent_color(i, 0.4)))


def _walls(wb, workspace: np.ndarray, t: float, height: float) -> None:
    (xmin, ymin), (xmax, ymax) = workspace
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    hx, hy, hz = (xmax - xmin) / 2 + t, (ymax - ymin) / 2 + t, height / 2
    boxes = {  # side: (centre, half sizes); inner faces exactly on the border
        "left": ([xmin - t / 2, cy], [t / 2, hy]),
        "right": ([xmax + t / 2, cy], [t / 2, hy]),
        "bottom": ([cx, ymin - t / 2], [hx, t / 2]),
        "top": ([cx, ymax + t / 2], [hx, t / 2]),
    }
    for side in WALL_SIDES:
        (px, py), (sx, sy) = boxes[side]
        wb.add("body", name=f"wall_{side}").add(
            "geom", name=f"wall_{side}", type="box", size=[sx, sy, hz], pos=[px, py, hz],
            conaffinity=1, margin=0.0, gap=CLEARANCE_MARGIN / 2, rgba=[0.55, 0.57, 0.62, 1.0])


def _cameras(wb, cx: float, cy: float, w: float, h: float) -> None:
    span = 1.1 * max(w, h)  # 5 % border on each side of the larger extent
    fovy = 45.0
    if span < MAX_ORTHO_FOVY:
        # orthographic: fovy is the vertical extent of the view in metres
        wb.add("camera", name="top", pos=[cx, cy, 2.0 * span], projection="orthographic", fovy=span)
    else:  # MuJoCo refuses a fovy of 180 or more, in metres too: look down from afar instead
        wb.add("camera", name="top", pos=[cx, cy, span / (2 * np.tan(np.radians(fovy / 2)))],
               fovy=fovy)
    dist = 1.25 * span / (2 * np.tan(np.radians(fovy / 2)))
    s = np.sqrt(0.5)
    wb.add("camera", name="tilted", pos=[cx, cy - s * dist, s * dist], fovy=fovy,
           xyaxes=[1, 0, 0, 0, s, s])
