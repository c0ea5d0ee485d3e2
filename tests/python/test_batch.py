"""`stereovo batch`: the local pool on rendered recordings and a broken one, resume and
--force, a manifest with per-source overrides, and Ray (inside a network namespace of its own,
loopback only) with the same results and a killed worker's task retried."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import stereovo_rs as sv
from stereovo_rs import batch
from stereovo_rs._stereovo_rs import _cli_main

HERE = Path(__file__).resolve().parent
FRAMES = {"street-a": 5, "street-b": 6, "street-c": 7}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """Three rendered KITTI folders (the car rig, 5-7 frames) and one whose calibration is
    garbage."""
    root = tmp_path_factory.mktemp("fleet")
    seq = sv.synth.car(max(FRAMES.values()))
    for name, n in FRAMES.items():
        d = root / name
        sv.synth.write_kitti_sequence(seq, d)
        # Fewer frames: drop the rest (the folders differ in content and length).
        for sub in ("image_0", "image_1"):
            for f in sorted((d / sub).iterdir())[n:]:
                f.unlink()
        for fname in ("times.txt", "poses.txt"):
            lines = (d / fname).read_text().splitlines()[:n]
            (d / fname).write_text("\n".join(lines) + "\n")
    broken = root / "broken"
    shutil.copytree(root / "street-a", broken)
    (broken / "calib.txt").write_text("this is not a calibration\n")
    return root


def stereovo_run(src, out, *extra):
    assert _cli_main(["stereovo", "run", str(src), "--out", str(out), *extra]) == 0


def rows_by_name(out):
    with open(out / "summary.csv", newline="") as f:
        return {r["name"]: r for r in csv.DictReader(f)}


def test_local_pool_runs_each_recording_as_stereovo_run_and_isolates_the_broken_one(fleet, tmp_path):
    out = tmp_path / "out"
    srcs = [str(fleet / n) for n in [*FRAMES, "broken"]]
    rc = batch.main([*srcs, "--out", str(out), "--workers", "2"])
    assert rc == 1  # one recording failed
    rows = rows_by_name(out)
    assert list(rows) == [*FRAMES, "broken"]
    assert list(next(iter(rows.values()))) == batch.COLUMNS
    bad = rows["broken"]
    assert bad["status"] == "failed" and "calib" in bad["error"].lower(), bad
    assert not (out / "broken").exists()
    for name, n in FRAMES.items():
        r = rows[name]
        assert r["status"] == "ok" and int(r["frames"]) == n and int(r["ok_frames"]) == n - 1, r
        d = out / name
        # The same bytes as `stereovo run` on it.
        ref = tmp_path / f"{name}.txt"
        stereovo_run(fleet / name, ref)
        assert (d / "trajectory.txt").read_bytes() == ref.read_bytes()
        tum = np.loadtxt(d / "trajectory.tum")
        assert tum.shape == (n, 8) and np.allclose(tum[:, 0], np.arange(n) / 10.0)
        assert len((d / "frames.csv").read_text().splitlines()) == n + 1
        m = json.loads((d / "metrics.json").read_text())
        # The rendered car (1 m a frame) is measured to about 0.05 % drift (tests/rigs.rs);
        # 0.5 % leaves room for these short drives.
        assert m["final_drift_pct"] < 0.5 and float(r["final_drift_pct"]) == pytest.approx(m["final_drift_pct"], abs=1e-6)
        assert abs(float(r["path_length"]) - (n - 1)) < 0.05
        run = json.loads((d / "run.json").read_text())
        assert run["identity"]["version"] == batch._version() and len(run["identity"]["digest"]) == 32
        assert run["engine"] == "local" and "[window]" in run["identity"]["params"]
    html = (out / "report.html").read_text()
    assert "street-b" in html and "<table" in html
    try:
        import matplotlib  # noqa: F401

        assert html.count("<img") == len(FRAMES)  # a top view per recording that ran
    except ImportError:
        assert "need matplotlib" in html
    assert not list(out.glob(".*tmp*"))


def test_resume_skips_what_is_done_after_a_killed_batch_and_force_runs_again(fleet, tmp_path):
    out = tmp_path / "out"
    srcs = [str(fleet / n) for n in FRAMES]
    # A batch killed once its first recording is in place: the others are not, and nothing
    # half-written is left under their names.
    p = subprocess.Popen([sys.executable, "-c", "import sys; from stereovo_rs.batch import main; sys.exit(main(sys.argv[1:]))",
                          *srcs, "--out", str(out), "--workers", "1"], stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while not (out / "street-a" / "run.json").exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert (out / "street-a" / "run.json").exists()
    done_before = {n for n in FRAMES if (out / n).exists()}
    for n in done_before:
        assert (out / n / "run.json").exists() and (out / n / "trajectory.tum").exists()
    assert not (out / "summary.csv").exists()
    first_mtime = (out / "street-a" / "trajectory.txt").stat().st_mtime_ns
    rows = batch.run(srcs, out, workers=2)
    assert [r["status"] for r in rows] == ["skipped" if n in done_before else "ok" for n in FRAMES]
    assert (out / "street-a" / "trajectory.txt").stat().st_mtime_ns == first_mtime
    assert not list(out.glob(".*tmp*"))
    # Changed parameters are a different run; so is --force.
    pf = tmp_path / "p.toml"
    pf.write_text("[window]\nsize = 0\n")
    rows = batch.run(srcs[:1], out, params=pf)
    assert rows[0]["status"] == "ok" and (out / "street-a" / "trajectory.txt").stat().st_mtime_ns != first_mtime
    again = (out / "street-a" / "trajectory.txt").stat().st_mtime_ns
    assert batch.run(srcs[:1], out, params=pf)[0]["status"] == "skipped"
    assert batch.run(srcs[:1], out, params=pf, force=True)[0]["status"] == "ok"
    assert (out / "street-a" / "trajectory.txt").stat().st_mtime_ns != again


def test_manifest_with_per_source_overrides_and_globs(fleet, tmp_path):
    man = tmp_path / "runs.toml"
    man.write_text(
        f"""
[[run]]
source = "{fleet / 'street-b'}"
name = "b-f2f"
[run.params.window]
size = 0

[[run]]
source = "{fleet / 'street-*'}"
"""
    )
    out = tmp_path / "out"
    rows = batch.run(out=out, manifest=man, workers=2)
    assert [r["name"] for r in rows] == ["b-f2f", *FRAMES]
    assert all(r["status"] == "ok" for r in rows), rows
    pf = tmp_path / "window.toml"
    pf.write_text("[window]\nsize = 0\n")
    ref = tmp_path / "ref.txt"
    stereovo_run(fleet / "street-b", ref, "--params", str(pf))
    assert (out / "b-f2f" / "trajectory.txt").read_bytes() == ref.read_bytes()
    assert "size = 0" in (out / "b-f2f" / "params.toml").read_text()
    # A CSV manifest: `section.field` columns are overrides.
    mc = tmp_path / "runs.csv"
    mc.write_text(f"source,name,window.size\n{fleet / 'street-b'},b-csv,0\n")
    rows = batch.run(out=out, manifest=mc)
    assert rows[0]["status"] == "ok"
    assert (out / "b-csv" / "trajectory.txt").read_bytes() == ref.read_bytes()


def _quat_wxyz(r):
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0:
        w = np.sqrt(1.0 + t) / 2
        return np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    q = np.empty(4)
    q[1 + i] = np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) / 2
    q[0] = (r[k, j] - r[j, k]) / (4 * q[1 + i])
    q[1 + j] = (r[j, i] + r[i, j]) / (4 * q[1 + i])
    q[1 + k] = (r[k, i] + r[i, k]) / (4 * q[1 + i])
    return q


def test_an_asl_folders_own_ground_truth_is_found_and_associated_by_time(tmp_path):
    from test_recording import T0, write_asl

    n = 6
    seq = sv.synth.car(n)
    src = tmp_path / "euroc-like"
    write_asl(src, seq, drop_right=None)
    # EuRoC's ground truth: the body (here cam0, T_BS = I) in a z-up world, at 200 Hz from
    # before the first image to after the last, interpolated between the frames' poses.
    w_0 = np.array([[0.0, 0.0, 1.0, 3.0], [-1.0, 0.0, 0.0, -2.0], [0.0, -1.0, 0.0, 1.5], [0.0, 0.0, 0.0, 1.0]])
    gt_dir = src / "mav0" / "state_groundtruth_estimate0"
    gt_dir.mkdir()
    lines = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []"]
    poses = np.asarray(seq.poses)
    for k in range(-4, 10 * (n - 1) + 5):
        i = min(max(k, 0), 10 * (n - 1)) // 10
        t = T0 + 5_000_000 * k
        p = w_0 @ poses[i]
        q = _quat_wxyz(p[:3, :3])
        lines.append(f"{t}," + ",".join(repr(float(v)) for v in (*p[:3, 3], *q)))
    (gt_dir / "data.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    rows = batch.run([str(src)], out=out)
    r = rows[0]
    assert r["status"] == "ok" and int(r["frames"]) == n, r
    m = json.loads((out / "euroc-like" / "metrics.json").read_text())
    assert m["ground_truth"].endswith("data.csv") and m["frames"] == n
    # Re-based on the first frame, the ground truth is the rendered poses again.
    g = sv.load_trajectory(str(out / "euroc-like" / "ground_truth.txt"))
    np.testing.assert_allclose(g, poses, atol=1e-9)
    assert m["final_drift_pct"] < 0.5, m


def test_compare_prints_the_change_in_drift(fleet, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    pf = tmp_path / "window.toml"
    pf.write_text("[window]\nsize = 0\n")
    srcs = [str(fleet / n) for n in FRAMES]
    batch.run(srcs, a)
    batch.run(srcs, b, params=pf)
    rows = batch.compare(a, b)
    assert [r["name"] for r in rows] == list(FRAMES)
    ra, rb = rows_by_name(a), rows_by_name(b)
    for r in rows:
        assert r["drift_change"] == pytest.approx(float(rb[r["name"]]["final_drift_pct"]) - float(ra[r["name"]]["final_drift_pct"]))
    assert batch.compare_main([str(a), str(b)]) == 0
    assert "street-c" in capsys.readouterr().out


def test_bad_batch_arguments_are_errors_naming_the_problem(fleet, tmp_path):
    with pytest.raises(ValueError, match="no recordings"):
        batch.run([], tmp_path / "o")
    pf = tmp_path / "bad.toml"
    pf.write_text("[window]\nsize = -3\n")
    with pytest.raises(Exception, match="window"):
        batch.run([str(fleet / "street-a")], tmp_path / "o", params=pf)
    rows = batch.run([str(tmp_path / "nowhere")], tmp_path / "o")
    assert rows[0]["status"] == "failed" and "nowhere" in rows[0]["error"]


def _netns_ok() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True).returncode == 0


@pytest.mark.skipif(not _netns_ok(), reason="needs `unshare -n` and `ip` (root) for a loopback-only network namespace")
def test_ray_gives_the_local_pools_results_and_retries_a_killed_worker(fleet, tmp_path):
    pytest.importorskip("ray", reason="Ray is the [ray] extra")
    local = tmp_path / "local"
    srcs = [str(fleet / n) for n in FRAMES]
    batch.run(srcs, local, workers=2)
    out = tmp_path / "ray"
    cfg = {"sources": srcs, "out": str(out), "kill": "street-c"}
    inner = f"ip link set lo up && exec {sys.executable} {HERE / 'ray_scenario.py'} '{json.dumps(cfg)}'"
    r = subprocess.run(["unshare", "-n", "sh", "-c", inner], capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, RAY_USAGE_STATS_ENABLED="0"))
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr[-4000:]}"
    rep = json.loads(r.stdout.strip().splitlines()[-1])
    assert rep["killed"], rep  # a worker was killed during its task
    rows = rows_by_name(out)
    assert list(rows) == list(FRAMES) and all(x["status"] == "ok" for x in rows.values()), rows
    for n in FRAMES:
        assert (out / n / "trajectory.txt").read_bytes() == (local / n / "trajectory.txt").read_bytes()
        assert json.loads((out / n / "run.json").read_text())["engine"].startswith("ray")
