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


def swallowing_patch(module: str, name: str, on_call: int = 1, sleep_s: int = 60,
                     also: tuple[str, ...] = ()) -> str:
    """Python source that replaces ``module.name`` with a function that swallows an interrupt,
    as CasADi's IPOPT interface does (it catches the exception the signal raised and returns).

    On its ``on_call``-th call it prints 'ready' and sleeps ``sleep_s`` seconds inside the
    ``try``, so a signal sent on reading 'ready' is always swallowed; then it calls the real
    function. ``also``: further modules whose attribute ``name`` is replaced too (re-exports).
    """
    lines = [f"import {module} as _m", f"_real = _m.{name}", "_calls = []",
             "def _swallowing(*args, **kwargs):",
             "    _calls.append(1)",
             f"    if len(_calls) == {on_call}:",
             "        try:",
             "            print('ready', flush=True)",
             f"            time.sleep({sleep_s})",
             "        except KeyboardInterrupt:",
             "            pass",
             "    return _real(*args, **kwargs)",
             f"_m.{name} = _swallowing"]
    for other in also:
        lines += [f"import {other}", f"{other}.{name} = _swallowing"]
    return "\n".join(lines) + "\n"
