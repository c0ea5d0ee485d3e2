"""No input hangs, aborts or misleads: huge declared sizes, out-of-range parameters, devices and
pipes as images, non-finite times, mathtext in titles, KITTI files in an unusual order, and the
messages that once pointed the wrong way. Each case once hung, aborted or printed a traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import stereovo_rs as sv

RUN = [sys.executable, "-c", "import sys; from stereovo_rs._cli import main; main(sys.argv[1:])"]


def cli(*args, timeout=120):
    return subprocess.run([*RUN, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def kitti(tmp_path_factory):
    d = tmp_path_factory.mktemp("k") / "K"
    sv.synth.write_kitti_sequence(sv.synth.car(3), d)
    return d


def toed_in_rig_toml(width: int, height: int) -> str:
    rig = sv.synth.paper_rig()
    text = rig.to_toml()
    # The paper's toed-in rig declaring another image size.
    return text.replace("width = 1392", f"width = {width}").replace("height = 1040", f"height = {height}")


def test_a_huge_declared_image_size_is_an_error_not_an_abort(tmp_path):
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    with pytest.raises(Exception, match="megapixels at most"):
        sv.Camera(k, 100000, 100000)
    # Below the bound but not the images' size: refused at the first pair, before any
    # rectification map is built (measured: 0.1 s, no allocation of the 1.3 GB maps).
    p = tmp_path / "rig.toml"
    p.write_text(toed_in_rig_toml(15000, 15000))
    with pytest.warns(UserWarning, match="15000x15000"):
        rig = sv.StereoRig.from_file(str(p))
    vo = sv.StereoOdometry(rig)
    img = np.zeros((480, 752), np.uint8)
    t0 = time.monotonic()
    with pytest.raises(Exception, match="752x480"):
        vo.process(img, img)
    assert time.monotonic() - t0 < 5


def test_the_size_bound_is_raised_and_lowered_by_its_environment_variable(monkeypatch):
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    monkeypatch.setenv("STEREOVO_MAX_PIXELS", str(20000 * 20000))
    assert sv.Camera(k, 20000, 20000).width == 20000
    monkeypatch.setenv("STEREOVO_MAX_PIXELS", "100000")
    with pytest.raises(Exception, match="STEREOVO_MAX_PIXELS"):
        sv.Camera(k, 640, 480)
    monkeypatch.setenv("STEREOVO_MAX_PIXELS", "lots")
    with pytest.raises(Exception, match="STEREOVO_MAX_PIXELS: 'lots'"):
        sv.Camera(k, 640, 480)


def test_ctrl_c_stops_a_long_render_between_frames():
    # 2000 car frames take minutes (about 0.1 s a frame); Ctrl-C must end the call within
    # a frame or two, as a KeyboardInterrupt.
    code = "import stereovo_rs as sv; print('go', flush=True); sv.synth.car(2000); print('finished')"
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "go"
    time.sleep(1.0)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert "KeyboardInterrupt" in err, err
    assert "finished" not in out
    assert time.monotonic() - t0 < 10


def test_parameters_out_of_range_are_refused_by_name():
    for section, field, value in [
        ("lk", "max_iterations", 10**12),
        ("lk", "epsilon", float("nan")),
        ("lk", "max_shift", -5.0),
        ("motion", "huber", float("inf")),
        ("harris", "border", 10**9),
        ("motion", "min_inliers", 10**12),
    ]:
        p = sv.Params()
        sec = getattr(p, section)
        setattr(sec, field, value)
        setattr(p, section, sec)
        with pytest.raises(Exception, match=f"{section}.{field}"):
            p.validate()
    p = sv.Params()
    p.threads = 100000
    with pytest.raises(Exception, match="threads"):
        p.validate()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_devices_and_pipes_as_images_are_refused_at_once(kitti, tmp_path):
    d = tmp_path / "K"
    import shutil

    shutil.copytree(kitti, d)
    zero = sorted((d / "image_0").iterdir())[1]
    zero.unlink()
    zero.symlink_to("/dev/zero")
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    with pytest.raises(Exception, match="not a regular file"):
        sv.load_image(str(zero))
    with pytest.raises(Exception, match="not a regular file"):
        sv.load_image(str(fifo))
    p = cli("run", d, "--out", tmp_path / "e.txt", "--on-bad-image", "stop", "-q", timeout=60)
    assert p.returncode == 1 and "not a regular file" in p.stderr, p.stderr


def test_non_finite_times_are_refused_when_given(kitti, tmp_path):
    t = tmp_path / "times.txt"
    t.write_text("0\nnan\n0.2\n")
    p = cli("run", kitti, "--out", tmp_path / "e.tum", "--format", "tum", "--times", t)
    assert p.returncode == 1 and "finite" in p.stderr, p.stderr
    p = cli("run", kitti, "--out", tmp_path / "e.tum", "--format", "tum", "--rate", "1e-320")
    assert p.returncode == 1 and "rate" in p.stderr, p.stderr
    with pytest.raises(Exception, match="finite"):
        sv.save_trajectory(str(tmp_path / "x.tum"), np.stack([np.eye(4)] * 3), "tum", [0.0, float("nan"), 1.0])


def test_plot_treats_titles_as_plain_text_and_says_what_it_wrote(kitti, tmp_path):
    pytest.importorskip("matplotlib")
    est = tmp_path / "e.txt"
    assert cli("run", kitti, "--out", est, "-q").returncode == 0
    out = tmp_path / "p.png"
    p = cli("plot", "--est", est, "--title", r"$\foo$", "--out", out)
    assert p.returncode == 0 and out.is_file(), p.stderr
    p = cli("plot", "--est", kitti / "calib.txt", "--out", out)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "calib.txt" in p.stderr, p.stderr
    adir = tmp_path / "adir"
    adir.mkdir()
    p = cli("plot", "--est", est, "--out", adir)
    assert p.returncode == 2 and "is a folder" in p.stderr, p.stderr
    assert not (tmp_path / "adir.png").exists()


def test_kitti_calib_with_a_comment_first_or_p1_before_p0_is_kitti(kitti, tmp_path):
    lines = (kitti / "calib.txt").read_text().splitlines()
    p0 = next(ln for ln in lines if ln.startswith("P0")) if any(ln.startswith("P0") for ln in lines) else "P0: " + lines[0]
    p1 = next(ln for ln in lines if ln.startswith("P1")) if any(ln.startswith("P1") for ln in lines) else "P1: " + lines[1]
    want = sv.StereoRig.from_file(str(kitti / "calib.txt"), image_size=(1241, 376))
    for text in (f"# calibrated 2024-05-01\n{p0}\n{p1}\n", f"{p1}\n{p0}\n"):
        c = tmp_path / "calib.txt"
        c.write_text(text)
        rig = sv.StereoRig.from_file(str(c), image_size=(1241, 376))
        assert abs(rig.baseline - want.baseline) < 1e-12


def test_messages_name_the_actual_problem(tmp_path):
    poses = np.stack([np.eye(4)] * 4)
    bad = poses.copy()
    bad[2, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"est\[2\] has a non-finite entry") as e:
        sv.evaluate(poses, bad)
    assert "calibration" not in str(e.value)
    rig = sv.synth.paper_rig()
    with pytest.raises(TypeError, match="numpy scalar of dtype uint8"):
        sv.estimate_pose(np.uint8(3), np.uint8(3), np.uint8(3), np.uint8(3), rig)
    c = tmp_path / "calib.txt"
    c.write_text("P0: 1e308 0 600 0 0 1e308 180 0 0 0 1 0\nP1: 1e308 0 600 -386 0 1e308 180 0 0 0 1 0\n")
    with pytest.raises(Exception, match="focal length"):
        sv.StereoRig.from_file(str(c), image_size=(1241, 376))
