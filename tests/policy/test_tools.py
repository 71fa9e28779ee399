"""uavlink plot-curves and train --set."""

import pytest

from policy.cli import parse_sets
from policy.config import ConfigError
from policy.plots import group_runs, plot_curves, read_progress, smooth
from uavlink.cli import main as uavlink_main


def test_plot_curves_writes_a_png(tmp_path):
    csv = tmp_path / "progress.csv"
    csv.write_text("global_step,update,charts/episode_coverage\n3200,1,0.2\n6400,2,\n9600,3,0.4\n")
    assert read_progress(csv)["charts/episode_coverage"][0] == 0.2
    assert smooth([1.0, float("nan"), 3.0], 2) == [1.0, 1.0, 2.0]
    out = plot_curves([csv, csv], ["a", "b"], tmp_path / "c.png", hlines=[("MILP", 0.9)])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert uavlink_main(["plot-curves", str(csv), "--hline", "MILP=0.9", "--out", str(tmp_path / "d.png")]) == 0
    assert (tmp_path / "d.png").is_file()
    assert uavlink_main(["plot-curves", str(csv), "--metric", "nope", "--out", str(tmp_path / "e.png")]) == 2


def test_seeds_sharing_a_label_are_one_band(tmp_path):
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    a.write_text("global_step,charts/episode_coverage\n100,0.2\n200,0.4\n300,0.6\n")
    b.write_text("global_step,charts/episode_coverage\n100,0.4\n200,0.6\n")
    c.write_text("global_step,charts/episode_coverage\n100,0.1\n")
    groups = group_runs([a, b, c], ["ours", "ours", "mappo"], "charts/episode_coverage", 1)
    assert [g[0] for g in groups] == ["ours", "mappo"]
    label, x, ys = groups[0]
    assert x == [1e-4, 2e-4] and ys == [[0.2, 0.4], [0.4, 0.6]]  # cut to the steps both seeds reached
    assert plot_curves([a, b, c], ["ours", "ours", "mappo"], tmp_path / "p.png").stat().st_size > 0
    d = tmp_path / "d.csv"
    d.write_text("global_step,charts/episode_coverage\n150,0.2\n")
    with pytest.raises(ValueError, match="different env steps"):
        group_runs([a, d], ["x", "x"], "charts/episode_coverage", 1)


def test_a_resumed_runs_repeated_steps_keep_the_later_rows(tmp_path):
    # stopped at 300 after the checkpoint at 200: the resume logs 300 again, then goes on
    csv = tmp_path / "progress.csv"
    csv.write_text("global_step,charts/episode_coverage\n100,0.1\n200,0.2\n300,0.9\n300,0.3\n400,0.4\n")
    cols = read_progress(csv)
    assert cols["global_step"] == [100, 200, 300, 400]
    assert cols["charts/episode_coverage"] == [0.1, 0.2, 0.3, 0.4]
    # a resume from an earlier checkpoint drops every row logged after it
    csv.write_text("global_step,charts/episode_coverage\n100,0.1\n200,0.9\n300,0.9\n200,0.2\n300,0.3\n")
    assert read_progress(csv)["charts/episode_coverage"] == [0.1, 0.2, 0.3]


def test_train_set_overrides_are_typed():
    assert parse_sets(["lr=3e-4", "update_epochs=3", "clip_vloss=false", "action_dist=clip"]) == {
        "lr": 3e-4,
        "update_epochs": 3,
        "clip_vloss": False,
        "action_dist": "clip",
    }
    for bad in (["nope=1"], ["lr"], ["update_epochs=two"], ["clip_vloss=maybe"]):
        with pytest.raises(ConfigError):
            parse_sets(bad)
