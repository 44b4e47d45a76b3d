"""The ``wide`` training family: valid, seeded, inside its documented ranges."""
import numpy as np
import pytest

from pdmsim.errors import InputError
from pdmsim.generators import AMAX_PER_VMAX, generate
from pdmsim.scenario import Scenario
from pdmsim.solvability import single_agent_solvable


def test_wide_draws_are_valid_and_inside_their_ranges():
    sides, square, hetero_r, hetero_v, counts = [], 0, 0, 0, []
    for seed in range(24):
        scn = generate("wide", seed=seed)
        Scenario.from_dict(scn.to_dict())  # valid by the format's own rules
        size = scn.workspace[1] - scn.workspace[0]
        big = size.max()
        sides.append(big)
        square += bool(np.isclose(size[0], size[1]))
        assert 1.0 <= big <= 4.0 and big / size.min() <= 2.0 + 1e-9
        assert 2 <= scn.n_agents <= 64 and 0 <= scn.n_obstacles <= 40
        assert np.all(scn.radii >= 0.01 * big - 1e-12) and np.all(scn.radii <= 0.06 * big + 1e-12)
        if scn.n_obstacles:
            assert np.all(scn.obstacle_radii >= 0.02 * big - 1e-12)
            assert np.all(scn.obstacle_radii <= 0.15 * big + 1e-12)
        np.testing.assert_allclose(scn.amax, AMAX_PER_VMAX * scn.vmax)
        assert np.all(scn.vmax >= 0.4 * big - 1e-12) and np.all(scn.vmax <= 0.6 * big + 1e-12)
        hetero_r += np.ptp(scn.radii) > 0
        hetero_v += np.ptp(scn.vmax) > 0
        counts.append((scn.n_agents, scn.n_obstacles))
        for i in range(min(scn.n_agents, 3)):
            assert single_agent_solvable(scn, i)
    assert min(sides) < 2.0 < max(sides) and 0 < square < 24
    assert hetero_r > 0 and hetero_v > 0 and len(set(counts)) > 12


def test_wide_is_seeded_and_takes_explicit_counts():
    a, b = generate("wide", seed=5), generate("wide", seed=5)
    assert a.to_dict() == b.to_dict()
    assert generate("wide", seed=6).to_dict() != a.to_dict()
    scn = generate("wide", seed=7, n_agents=8, n_obstacles=0)
    assert scn.n_agents == 8 and scn.n_obstacles == 0 and scn.name == "wd-0007"
    with pytest.raises(InputError, match="n_agents"):
        generate("wide", seed=0, n_agents=65)
    with pytest.raises(InputError, match="n_obstacles"):
        generate("wide", seed=0, n_obstacles=41)
