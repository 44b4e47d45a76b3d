import json

import pytest


def scenario_dict(**over):
    """A small valid scenario as a dict (two agents swapping across an open square)."""
    d = {
        "format": "pdmsim.scenario/1",
        "name": "t",
        "family": "test",
        "workspace": [[0.0, 0.0], [1.0, 1.0]],
        "horizon": 21,
        "dt": 0.1,
        "agents": [
            {"start": [0.1, 0.5], "goal": [0.9, 0.5], "radius": 0.05, "vmax": 0.8},
            {"start": [0.9, 0.5], "goal": [0.1, 0.5], "radius": 0.05, "vmax": 0.8},
        ],
        "obstacles": [{"center": [0.5, 0.85], "radius": 0.05}],
    }
    d.update(over)
    return d


@pytest.fixture
def write_json(tmp_path):
    def _write(obj, name="x.json"):
        p = tmp_path / name
        p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
        return p
    return _write
