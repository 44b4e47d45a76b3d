"""The benchmark's pictures: one PNG per suite from the summary rows, and the rows read back
from a summary.md table."""
import imageio.v3 as iio
import pytest

from pdmsim import bench_plots
from pdmsim.bench import report as bench


def rows():
    base = dict(instances=20, planned=20, errors=0, violation_rate=0.0, success=100.0,
                success_margin=100.0, executed_ok=100.0, path_length=4.2, length_ratio=1.54,
                length_ratio_success=1.54, time_median_s=1.3, time_p90_s=3.1, contacts_mean=0.0,
                contact_free=100.0, min_clearance_agent_agent=0.0024,
                min_clearance_agent_obstacle=0.0021, goals_reached=100.0)
    return [dict(base, suite="OD1", method="pdm"),
            dict(base, suite="OD1", method="orca", success=0.0, success_margin=0.0,
                 executed_ok=0.0, length_ratio=0.77, length_ratio_success=None,
                 goals_reached=48.0, contacts_mean=0.05, violation_rate=0.18,
                 min_clearance_agent_agent=-0.0005),
            dict(base, suite="NC1", method="pdm")]


def test_markdown_round_trip():
    back = bench_plots.summary_from_markdown(bench.summary_markdown(rows()))
    assert [(r["suite"], r["method"]) for r in back] == [("OD1", "pdm"), ("OD1", "orca"), ("NC1", "pdm")]
    orca = back[1]
    assert orca["length_ratio"] == pytest.approx(0.77) and orca["goals_reached"] == 48
    assert orca["length_ratio_success"] is None                       # '-' in the table
    assert orca["min_clearance_agent_agent"] == pytest.approx(-0.0005)  # mm back to m


def test_one_png_per_suite_with_the_goals_share(tmp_path):
    paths = bench_plots.plot_summary(rows(), tmp_path / "plots")
    assert sorted(p.name for p in paths) == ["NC1.png", "OD1.png"]
    img = iio.imread(paths[1])
    assert img.shape[0] >= 500 and img.shape[1] >= 800  # large panels
    # the length panel says why orca's ratio is below 1
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot()
    bench_plots._length(ax, rows()[:2], [0, 1])
    texts = [t.get_text() for t in ax.texts]
    assert "0.77\ngoals 48 %" in texts and "1.54" in texts


def test_cli_redraws_from_a_table(tmp_path, capsys):
    table = tmp_path / "summary.md"
    table.write_text(bench.summary_markdown(rows()))
    assert bench_plots.main([str(table), "-o", str(tmp_path)]) == 0
    assert (tmp_path / "OD1.png").is_file() and (tmp_path / "NC1.png").is_file()
    empty = tmp_path / "empty.md"
    empty.write_text("no table\n")
    assert bench_plots.main([str(empty), "-o", str(tmp_path)]) == 2
