"""Property-based: mutated scenarios, plans and options never break the command's contract.

For generate, plan (pp, straight), check, project and simulate (no video): the exit status
is 0, 1 or 2; a 2 comes with exactly one line on stderr that names the file or the option
at fault; no traceback is printed; a 2 leaves no file behind (the output path absent, no
temporary file in the folder), while a 0 or 1 of a command that always writes has written its
output; and what a 0 or 1 prints agrees with it (check's verdict, simulate's FAILED lines).
"""
import contextlib
import copy
import io
import json
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pdmsim.cli import main
from conftest import scenario_dict

SETTINGS = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])

WEIRD = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.sampled_from([-1, 0, 1, 2, 10**4, 10**7, 10**400, -10**400]),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, 1e308, -1e308, 1e-7, 0.5]),
    st.text(max_size=4), st.lists(st.integers(-3, 3), max_size=3),
    st.just([[[[]]]]), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))

RAW = st.sampled_from(["", "{", "[]", "null", "1e999", "[" * 3000 + "]" * 3000,
                       '{"format": NaN}', "\udcff", "0" * 10])


def _paths(obj, path=()):
    yield path
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, path + (k,))
    elif isinstance(obj, list):
        for k, v in enumerate(obj):
            yield from _paths(v, path + (k,))


@st.composite
def mutated(draw, base):
    """JSON text: ``base`` with one to three nodes replaced, deleted or given an extra key,
    or (rarely) raw text that is not a valid document."""
    if draw(st.integers(0, 9)) == 0:
        return draw(RAW)
    obj = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(list(_paths(obj))))
        if not path:
            continue
        parent = obj
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "replace", "delete", "extra", "scale", "nudge",
                                       "nudge", "nudge"]))
        if action == "replace":
            parent[path[-1]] = draw(WEIRD)
        elif action == "delete":
            del parent[path[-1]]
        elif action == "extra" and isinstance(parent, dict):
            parent[draw(st.text(max_size=5))] = draw(WEIRD)
        elif action == "scale" and isinstance(parent[path[-1]], (int, float)) \
                and not isinstance(parent[path[-1]], bool):
            parent[path[-1]] = parent[path[-1]] * draw(st.sampled_from([-1, 0, 1e-9, 1e3, 1e9, 1e300]))
        elif action == "nudge" and isinstance(parent[path[-1]], (int, float)) \
                and not isinstance(parent[path[-1]], bool):
            parent[path[-1]] = parent[path[-1]] + draw(st.floats(-0.3, 0.3))
    return json.dumps(obj)


def _base_plan():
    from pdmsim.scenario import Scenario

    s = Scenario.from_dict(scenario_dict())
    return {"format": "pdmsim.plan/1", "scenario": "t", "method": "straight", "dt": 0.1,
            "trajectories": s.straight_line().round(6).tolist(), "info": {}}


BASE_SCENARIO = scenario_dict()
BASE_PLAN = _base_plan()


def _culprits(argv) -> list[str]:
    """What a refusal of ``argv`` may name: its input files and its options."""
    names = [Path(str(a)).name for a in argv[1:] if str(a).endswith(".json")]
    return names + [str(a) for a in argv if str(a).startswith("--")] + ["family", "-o"]


def run_contract(argv, folder: Path, out: Path | None, always_writes: bool = False):
    """Run ``pdmsim argv`` in-process and assert the contract (module docstring)."""
    before = sorted(p.name for p in folder.iterdir())
    err, std = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
        code = main([str(a) for a in argv])
    text = err.getvalue()
    assert code in (0, 1, 2), (code, argv, text)
    assert "Traceback" not in text, text
    if code == 2:
        lines = text.strip().splitlines()
        assert len(lines) == 1, text
        assert any(c in lines[0] for c in _culprits(argv)), (lines[0], argv)
        assert sorted(p.name for p in folder.iterdir()) == before, argv
    if out is not None and code == 2:
        assert not out.exists()
    if out is not None and always_writes and code in (0, 1):
        assert out.is_file(), (code, argv, text)
    return code, std.getvalue()


def _files(folder: Path, scenario: str, plan: str | None = None):
    (folder / "s.json").write_text(scenario, errors="surrogateescape")
    if plan is not None:
        (folder / "p.json").write_text(plan, errors="surrogateescape")
    return folder / "s.json", folder / "p.json"


@SETTINGS
@given(family=st.sampled_from(["narrow-corridor", "obstacle-dense", "agent-dense", "circle-swap",
                               "nope", ""]),
       seed=st.one_of(st.integers(-3, 50), st.sampled_from([2**63, 2**64, -2**70])),
       agents=st.one_of(st.none(), st.integers(-2, 12), st.sampled_from([10**3, 10**9])),
       obstacles=st.one_of(st.none(), st.integers(-2, 25), st.just(10**6)),
       name=st.one_of(st.none(), st.text(max_size=6)))
def test_generate_keeps_the_contract(family, seed, agents, obstacles, name):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        out = folder / "g.json"
        argv = ["generate", family, "--seed", seed, "-o", out]
        if agents is not None:
            argv += ["--agents", agents]
        if obstacles is not None:
            argv += ["--obstacles", obstacles]
        if name is not None and not name.startswith("-"):
            argv += ["--name", name]
        run_contract(argv, folder, out, always_writes=True)


@SETTINGS
@given(scenario=mutated(BASE_SCENARIO), method=st.sampled_from(["pp", "straight"]),
       seed=st.sampled_from([0, 1, -1, 2**64]), limit=st.sampled_from([None, "2", "0", "-1", "nan", "1e300"]))
def test_plan_keeps_the_contract(scenario, method, seed, limit):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        s, _ = _files(folder, scenario)
        out = folder / "out.json"
        argv = ["plan", s, "--method", method, "--seed", seed, "-o", out]
        if limit is not None:
            argv += ["--time-limit", limit]
        run_contract(argv, folder, out, always_writes=method == "straight")


@SETTINGS
@given(scenario=st.one_of(st.just(json.dumps(BASE_SCENARIO)), mutated(BASE_SCENARIO)),
       plan=mutated(BASE_PLAN), as_json=st.booleans())
def test_check_keeps_the_contract(scenario, plan, as_json):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        s, p = _files(folder, scenario, plan)
        code, out = run_contract(["check", s, p] + (["--json"] if as_json else []), folder, None)
        if as_json and code in (0, 1):  # strict JSON: no NaN or Infinity
            r = json.loads(out, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
            assert r["feasible"] is (code == 0)
        elif code in (0, 1):
            assert out.split(":")[0] == ("feasible" if code == 0 else "INFEASIBLE"), out


@SETTINGS
@given(scenario=st.one_of(st.just(json.dumps(BASE_SCENARIO)), mutated(BASE_SCENARIO)),
       plan=mutated(BASE_PLAN), margin=st.sampled_from([None, "0", "0.01", "-1", "inf", "1e9"]))
def test_project_keeps_the_contract(scenario, plan, margin):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        s, p = _files(folder, scenario, plan)
        out = folder / "q.json"
        argv = ["project", s, p, "--time-limit", "5", "-o", out]
        if margin is not None:
            argv += ["--margin", margin]
        run_contract(argv, folder, out, always_writes=True)


@SETTINGS
@given(scenario=st.one_of(st.just(json.dumps(BASE_SCENARIO)), mutated(BASE_SCENARIO)),
       plan=mutated(BASE_PLAN), as_json=st.booleans())
def test_simulate_keeps_the_contract(scenario, plan, as_json):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        s, p = _files(folder, scenario, plan)
        code, out = run_contract(["simulate", s, p] + (["--json"] if as_json else []), folder, None)
        if code in (0, 1) and not as_json:  # exit 1 exactly when a cause is named
            assert ("FAILED " in out) is (code == 1), out
