"""Augmentation: D4 is a group of 8 distinct maps and keeps feasible samples feasible."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from pdmsim.constraints import check, path_length
from pdmsim.errors import InputError
from pdmsim.scenario import Scenario
from planners.classical.prioritized import plan_prioritized
from planners.diffusion.augment import (MATRICES, N_SYMMETRIES, Sample, apply_symmetry, compose,
                                        inverse, permute_agents, random_augment, transform_points)


@pytest.fixture(scope="module")
def solved():
    """A feasible plan with obstacles off-centre and agents of different sizes and speeds."""
    scn = Scenario("aug", "test", np.array([[0.0, 0.0], [1.0, 1.0]]), 40, 0.1,
                   np.array([[0.1, 0.2], [0.85, 0.3], [0.5, 0.9]]),
                   np.array([[0.8, 0.75], [0.2, 0.7], [0.45, 0.1]]),
                   np.array([0.02, 0.03, 0.025]), np.array([0.5, 0.4, 0.45]),
                   np.array([[0.3, 0.45], [0.65, 0.55]]), np.array([0.06, 0.05])).validate()
    res = plan_prioritized(scn, seed=0, margin=0.0)
    assert res.solved
    return scn, Sample.from_scenario(scn, res.trajectories)


def test_eight_distinct_orthogonal_maps():
    flat = {tuple(m.ravel()) for m in MATRICES}
    assert len(flat) == N_SYMMETRIES == 8
    for m in MATRICES:
        np.testing.assert_array_equal(m @ m.T, np.eye(2))
    # They act differently on a generic point, too.
    pts = {tuple(np.round(transform_points(np.array([0.1, 0.3]), k), 12)) for k in range(8)}
    assert len(pts) == 8


def test_group_closure_identity_inverse_associativity():
    for a, b in itertools.product(range(8), repeat=2):
        c = compose(a, b)
        np.testing.assert_array_equal(MATRICES[c], MATRICES[a] @ MATRICES[b])
        x = np.array([[0.12, 0.77]])
        np.testing.assert_allclose(transform_points(transform_points(x, b), a), transform_points(x, c))
    assert all(compose(0, a) == a == compose(a, 0) for a in range(8))
    assert all(compose(a, inverse(a)) == 0 for a in range(8))
    for a, b, c in itertools.product(range(8), repeat=3):
        assert compose(compose(a, b), c) == compose(a, compose(b, c))


def test_every_symmetry_keeps_the_sample_feasible(solved):
    scn, s = solved
    base = check(scn, s.trajectories)
    for k in range(8):
        t = apply_symmetry(s, k)
        t_scn = t.to_scenario(scn).validate()
        rep = check(t_scn, t.trajectories)
        assert rep.feasible, (k, rep.details)
        assert rep.path_length == pytest.approx(base.path_length, abs=1e-12)
    # Non-trivial maps really move the obstacles.
    assert not np.allclose(apply_symmetry(s, 1).obstacle_centers, s.obstacle_centers)


def test_symmetry_about_an_offset_workspace():
    ws = np.array([[2.0, -1.0], [4.0, 1.0]])
    x = np.array([[2.5, 0.5]])
    for k in range(8):
        y = transform_points(x, k, ws)
        assert np.all((y >= ws[0]) & (y <= ws[1]))
    with pytest.raises(InputError, match="not square"):
        transform_points(x, 1, np.array([[0.0, 0.0], [2.0, 1.0]]))


def test_permutation_keeps_feasible_and_relabels(solved):
    scn, s = solved
    perm = np.array([2, 0, 1])
    t = permute_agents(s, perm)
    np.testing.assert_array_equal(t.radii, s.radii[perm])
    np.testing.assert_array_equal(t.trajectories[0], s.trajectories[2])
    assert check(t.to_scenario(scn).validate(), t.trajectories).feasible
    with pytest.raises(InputError, match="permutation"):
        permute_agents(s, np.array([0, 0, 1]))


def test_random_augment_is_seeded_and_feasible(solved):
    scn, s = solved
    a, ka, pa = random_augment(s, np.random.default_rng(3))
    b, kb, pb = random_augment(s, np.random.default_rng(3))
    assert ka == kb and np.array_equal(pa, pb)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    assert check(a.to_scenario(scn).validate(), a.trajectories).feasible
    assert path_length(a.trajectories) == pytest.approx(path_length(s.trajectories))
    seen = {random_augment(s, np.random.default_rng(i))[1] for i in range(200)}
    assert seen == set(range(8))
