"""Free data augmentation: the square's 8 symmetries and agent permutations.

A solved instance stays solved when the whole picture is rotated by a multiple of 90 degrees
or mirrored about the workspace centre (the dihedral group D4: every distance is kept and a
square workspace maps onto itself), and when the agents are relabelled. So the training loop
draws one of these maps per sample instead of storing 8 x N! copies.

A ``Sample`` holds one instance as arrays: trajectories (N, H, 2), starts, goals (N, 2),
radii, vmax (N,), obstacle_centers (M, 2), obstacle_radii (M,), boxes (B, 5) ``[cx, cy, w, h,
angle]``, mover_radii (V,) and mover_paths (V arrays (K, 3) ``[t, x, y]``); units metres,
seconds, radians. A symmetry moves every centre and path point and turns each box's axis.
Element ``k`` of D4 is ``MATRICES[k]`` (2, 2): k = 0..3 rotate by k * 90 degrees
counter-clockwise, k = 4..7 mirror x -> -x (about the centre) and then rotate by (k-4) * 90.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from pdmsim.errors import InputError
from pdmsim.scenario import Scenario

_ROT = np.array([[0, -1], [1, 0]])
_MIRROR = np.array([[-1, 0], [0, 1]])
MATRICES = np.stack([np.linalg.matrix_power(_ROT, k) for k in range(4)]
                    + [np.linalg.matrix_power(_ROT, k) @ _MIRROR for k in range(4)]).astype(int)
N_SYMMETRIES = 8
UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 1.0]])


@dataclass(frozen=True)
class Sample:
    trajectories: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    radii: np.ndarray
    vmax: np.ndarray
    obstacle_centers: np.ndarray
    obstacle_radii: np.ndarray
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    mover_radii: np.ndarray = field(default_factory=lambda: np.zeros((0,)))
    mover_paths: tuple = ()

    @classmethod
    def from_scenario(cls, scn: Scenario, trajectories: np.ndarray) -> "Sample":
        return cls(np.asarray(trajectories, float), scn.starts, scn.goals, scn.radii, scn.vmax,
                   scn.obstacle_centers, scn.obstacle_radii, scn.boxes, scn.mover_radii, scn.mover_paths)

    def to_scenario(self, like: Scenario) -> Scenario:
        """The scenario of this sample, with ``like``'s workspace, horizon, dt, name, family
        and obstacle numbering."""
        return replace(like, starts=self.starts, goals=self.goals, radii=self.radii, vmax=self.vmax,
                       obstacle_centers=self.obstacle_centers, obstacle_radii=self.obstacle_radii,
                       boxes=self.boxes, mover_radii=self.mover_radii, mover_paths=self.mover_paths)


def compose(a: int, b: int) -> int:
    """The index c with MATRICES[c] == MATRICES[a] @ MATRICES[b] (apply b first, then a)."""
    m = MATRICES[a] @ MATRICES[b]
    return int(np.flatnonzero(np.all(MATRICES == m, axis=(1, 2)))[0])


def inverse(a: int) -> int:
    """The index of MATRICES[a]'s inverse."""
    return next(b for b in range(N_SYMMETRIES) if compose(a, b) == 0)


def transform_points(x: np.ndarray, k: int, workspace: np.ndarray = UNIT_SQUARE) -> np.ndarray:
    """Apply element ``k`` about the workspace centre to points x (..., 2) [m]."""
    workspace = np.asarray(workspace, float)
    size = workspace[1] - workspace[0]
    # Odd rotations and the mirrors about a diagonal swap the axes: only a square is kept.
    if abs(size[0] - size[1]) > 1e-12 * max(size) and _swaps_axes(k):
        raise InputError(f"augment: symmetry {k} swaps the axes, the workspace {workspace.tolist()} is not square")
    c = workspace.mean(axis=0)
    return c + (np.asarray(x, float) - c) @ MATRICES[k].T


def _swaps_axes(k: int) -> bool:
    return MATRICES[k][0, 0] == 0


def apply_symmetry(s: Sample, k: int, workspace: np.ndarray = UNIT_SQUARE) -> Sample:
    """The sample under D4 element ``k`` (0..7); radii, speeds and obstacle sizes unchanged."""
    if not 0 <= int(k) < N_SYMMETRIES:
        raise InputError(f"augment: symmetry index must be 0..7, got {k}")
    t = lambda x: transform_points(x, int(k), workspace)  # noqa: E731
    boxes = np.array(s.boxes, float).reshape(-1, 5)
    if len(boxes):
        axis = np.stack([np.cos(boxes[:, 4]), np.sin(boxes[:, 4])], 1) @ MATRICES[int(k)].T
        boxes[:, :2] = t(boxes[:, :2])
        boxes[:, 4] = np.arctan2(axis[:, 1], axis[:, 0])  # the w side's direction, turned
    paths = tuple(np.concatenate([p[:, :1], t(p[:, 1:])], axis=1) for p in s.mover_paths)
    return replace(s, trajectories=t(s.trajectories), starts=t(s.starts), goals=t(s.goals),
                   obstacle_centers=t(s.obstacle_centers).reshape(-1, 2), boxes=boxes, mover_paths=paths)


def permute_agents(s: Sample, perm: np.ndarray) -> Sample:
    """Relabel agents: new agent i is old agent ``perm[i]``; ``perm`` (N,) a permutation."""
    perm = np.asarray(perm)
    n = len(s.starts)
    if perm.shape != (n,) or not np.array_equal(np.sort(perm), np.arange(n)):
        raise InputError(f"augment: perm must be a permutation of 0..{n - 1}")
    return replace(s, trajectories=s.trajectories[perm], starts=s.starts[perm], goals=s.goals[perm],
                   radii=s.radii[perm], vmax=s.vmax[perm])


def random_augment(s: Sample, rng: np.random.Generator, workspace: np.ndarray = UNIT_SQUARE,
                   permute: bool = True) -> tuple[Sample, int, np.ndarray]:
    """One random symmetry (uniform over the 8; over the 4 that keep a non-square workspace)
    and, with ``permute``, a random relabelling. Returns (sample, k, perm)."""
    size = np.ptp(np.asarray(workspace, float), axis=0)
    allowed = [k for k in range(N_SYMMETRIES) if abs(size[0] - size[1]) <= 1e-12 * max(size) or not _swaps_axes(k)]
    k = int(rng.choice(allowed))
    n = len(s.starts)
    perm = rng.permutation(n) if permute else np.arange(n)
    return permute_agents(apply_symmetry(s, k, workspace), perm), k, perm
