"""Optional extras: plotting (matplotlib) and rerun logging (rerun-sdk); skipped when absent."""

import numpy as np
import pytest

import stereovo_rs as svo
from stereovo_rs._cli import main


def test_plot_writes_png(tmp_path):
    pytest.importorskip("matplotlib")
    seq = svo.synth.demo_sequence(4)
    vo = svo.StereoOdometry(seq.rig, svo.Params())
    for l, r in zip(seq.left, seq.right):
        vo.process(l, r)
    est = tmp_path / "est.txt"
    vo.save_trajectory(str(est))
    from stereovo_rs.plot import plot_run

    out = plot_run(est, tmp_path / "p.png", gt=None)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rerun_recording(tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "demo.rrd"
    with pytest.raises(SystemExit) as e:
        main(["demo", "--frames", "3", "--rerun", str(rrd), "--out", str(tmp_path / "t.txt")])
    assert e.value.code == 0
    assert rrd.stat().st_size > 50_000
    assert svo.load_trajectory(str(tmp_path / "t.txt")).shape == (3, 4, 4)


def test_points_and_load_image(tmp_path):
    seq = svo.synth.demo_sequence(2)
    est = svo.estimate_pose(seq.left[0], seq.right[0], seq.left[1], seq.right[1], seq.rig, svo.Params())
    assert est.points.shape == (est.num_inliers, 3) and np.all(est.points[:, 2] > 0)
    with pytest.raises(OSError):
        svo.load_image(str(tmp_path / "missing.png"))
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(svo.ImageDecodeError, match="bad.png"):
        svo.load_image(str(bad))


def test_missing_plot_extra_is_one_line(tmp_path, monkeypatch):
    # As if matplotlib were not installed: the command exits with the fix, no traceback.
    monkeypatch.setitem(__import__("sys").modules, "matplotlib", None)
    est = tmp_path / "est.txt"
    est.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(SystemExit) as e:
        main(["plot", "--est", str(est), "--out", str(tmp_path / "p.png")])
    assert str(e.value) == "stereovo: plotting needs matplotlib: pip install 'stereovo-rs[plot]'"
