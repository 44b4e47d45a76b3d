import numpy as np
import pytest

from controllers.tracker import tracking_error_bound
from pdmsim.errors import InputError
from pdmsim.margins import inflated, resolve_margins, tracking_margins
from pdmsim.scenario import Scenario
from conftest import scenario_dict


def test_default_margin_is_the_trackers_bound_per_agent():
    d = scenario_dict()
    d["agents"][1]["vmax"] = 0.4
    s = Scenario.from_dict(d)
    expected = tracking_error_bound(np.array([0.8, 0.4]), 0.1)
    np.testing.assert_allclose(tracking_margins(s), expected)
    np.testing.assert_allclose(resolve_margins(s), expected)   # endpoints are far from everything
    np.testing.assert_allclose(inflated(s, 0.01).radii, s.radii + 0.01)
    np.testing.assert_allclose(inflated(s, 0.01).obstacle_radii, s.obstacle_radii)


def test_cap_at_endpoints_and_bad_values():
    d = scenario_dict()
    d["agents"][0]["start"] = [0.052, 0.5]     # 2 mm from the left wall
    s = Scenario.from_dict(d)
    np.testing.assert_allclose(resolve_margins(s, 0.005), [0.002, 0.005])
    for bad in (-0.1, float("nan"), [0.1, 0.1, 0.1]):
        with pytest.raises(InputError, match="margin"):
            resolve_margins(s, bad)
