"""``uavlink animate`` writes a GIF and a snapshot."""

from PIL import Image

from uavlink.cli import main


def test_animate_writes_gif_and_snapshot(tmp_path, capsys):
    gif, png = tmp_path / "ep.gif", tmp_path / "snap.png"
    rc = main(
        [
            "animate",
            "--num-uavs",
            "2",
            "--num-nodes",
            "3",
            "--steps",
            "6",
            "--stride",
            "2",
            "--out",
            str(gif),
            "--snapshot",
            str(png),
            "--no-progress",
        ]
    )
    assert rc == 0
    with Image.open(gif) as im:
        assert im.n_frames == 4  # steps 0, 2, 4, 6
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "mean coverage" in capsys.readouterr().out


def test_animate_rejects_a_non_gif_output(tmp_path, capsys):
    assert main(["animate", "--out", str(tmp_path / "ep.mp4"), "--no-progress"]) == 2
    assert ".gif" in capsys.readouterr().err
