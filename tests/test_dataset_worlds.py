"""Dataset files with boxes and moving cylinders (``pdmsim.dataset/2``), and the files of
before them (``pdmsim.dataset/1``), which must still load."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pdmsim.cli import main
from pdmsim.constraints import check
from pdmsim.dataset import build_dataset, instance_seed, load_dataset, write_npz
from pdmsim.dataset_file import FORMAT, FORMAT_WORLDS, WORLD_KEYS
from pdmsim.generators import generate
from pdmsim.geometry import box_signed_distance, mover_positions
from planners.diffusion.augment import Sample, apply_symmetry, transform_points

OLD = Path(__file__).parent / "golden" / "dataset-v1.npz"  # written by the code of 2b8cf30


def _kept(families, seed=3):
    scns = [generate(f, seed=seed) for f in families]
    return scns, [dict(scenario=s, trajectories=s.straight_line(), index=i, seed=seed, stats={"time_s": 1.0})
                  for i, s in enumerate(scns)]


def test_a_file_of_the_first_format_still_loads():
    z = np.load(OLD)
    assert str(z["format"]) == FORMAT and not set(WORLD_KEYS) & set(z.files)
    data = load_dataset(OLD)
    assert [d.spec for d in data] == ["obstacle-dense:3", "circle-swap:3"]
    for d, (family, seed) in zip(data, [("obstacle-dense", 11), ("circle-swap", 12)]):
        assert d.scenario.to_dict() == generate(family, seed=seed, n_agents=3).to_dict()
        assert d.scenario.n_boxes == d.scenario.n_movers == 0
        assert check(d.scenario, d.trajectories).feasible


def test_boxes_and_moving_cylinders_round_trip(tmp_path):
    families = ["warehouse", "rooms", "crossing", "obstacle-dense"]
    scns, kept = _kept(families)
    out = tmp_path / "w.npz"
    write_npz(out, families, 0, kept)
    assert str(np.load(out)["format"]) == FORMAT_WORLDS
    back = load_dataset(out)
    assert [b.scenario.family for b in back] == families
    for a, b in zip(scns, back):
        assert b.scenario.to_dict() == a.to_dict()  # every box, path and obstacle number
        assert np.array_equal(b.trajectories, a.straight_line())
    assert back[0].scenario.n_boxes == scns[0].n_boxes > 0
    assert back[2].scenario.n_movers == scns[2].n_movers > 0
    # a file of static cylinders keeps the first format and its keys
    write_npz(tmp_path / "c.npz", ["obstacle-dense"], 0, kept[3:])
    z = np.load(tmp_path / "c.npz")
    assert str(z["format"]) == FORMAT and not set(WORLD_KEYS) & set(z.files)


def test_a_built_crossing_file_holds_plans_that_pass_check_against_its_movers(tmp_path):
    out = tmp_path / "x.npz"
    summary = build_dataset(["crossing"], 1, out, seed=5, workers=1, progress=False)
    assert summary["solved"] == 1 and summary["format"] == FORMAT_WORLDS
    (d,) = load_dataset(out)
    scn = generate("crossing", seed=instance_seed(5, 0))
    assert d.scenario.to_dict() == scn.to_dict() and scn.n_movers > 0
    assert check(d.scenario, d.trajectories).feasible
    # the movers matter: without them the straight line is fine, with them it is caught
    assert not check(d.scenario, d.scenario.straight_line()).feasible


def _tampered(tmp_path, key, edit) -> Path:
    _, kept = _kept(["warehouse", "crossing"])
    good = tmp_path / "good.npz"
    write_npz(good, ["warehouse", "crossing"], 0, kept)
    arr = dict(np.load(good))
    edit(arr[key])
    bad = tmp_path / "bad.npz"
    with open(bad, "wb") as fh:
        np.savez_compressed(fh, **arr)
    return bad


@pytest.mark.parametrize("key, edit, says", [
    ("boxes", lambda a: a.__setitem__((0, 1, 2), -0.1), "instance 0: boxes"),
    ("mover_paths", lambda a: a.__setitem__((1, 0, 1, 0), -1.0), "instance 1: mover_paths: mover 0"),
    ("mover_radii", lambda a: a.__setitem__((1, 2), np.nan), "instance 1: mover_radii"),
    ("obstacle_ids", lambda a: a.__setitem__((0, 0), 1), "instance 0: obstacle_ids"),
    ("n_boxes", lambda a: a.__setitem__(0, 99), "instance 0: n_boxes"),
])
def test_a_bad_world_field_is_one_line_exit_2_naming_file_instance_and_field(tmp_path, capsys, key, edit, says):
    bad = _tampered(tmp_path, key, edit)
    out = tmp_path / "m.pt"
    assert main(["train", str(bad), "-o", str(out), "--steps", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(bad) in err and says in err
    assert not out.exists()


@pytest.mark.parametrize("k", range(8))
def test_symmetries_move_boxes_and_movers_with_the_picture(k):
    rng = np.random.default_rng(k)
    boxes = np.column_stack([rng.uniform(0.2, 0.8, (5, 2)), rng.uniform(0.05, 0.3, (5, 2)),
                             rng.uniform(-3, 3, 5)])
    paths = (np.array([[0.0, 0.2, 0.3], [1.0, 0.7, 0.4], [2.5, 0.5, 0.9]]),)
    s = Sample(np.zeros((1, 2, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1), np.ones(1),
               np.zeros((0, 2)), np.zeros(0), boxes, np.array([0.05]), paths)
    t = apply_symmetry(s, k)
    p = rng.uniform(0, 1, (200, 2))
    assert np.allclose(box_signed_distance(transform_points(p, k), t.boxes), box_signed_distance(p, boxes))
    times = np.linspace(-1, 3, 17)
    assert np.allclose(mover_positions(t.mover_paths, times), transform_points(mover_positions(paths, times), k))
