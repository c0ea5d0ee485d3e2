"""Never lose a user's data: every case that once deleted, overwrote or wrote through a user's
files, each with sentinel files and folders beside the outputs that must stay byte-identical.
`stereovo batch` (names, places, locks, foreign folders, replaced results, Ctrl-C) and
`stereovo run` (outputs onto inputs, symbolic links, Ctrl-C from the wheel's command)."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import stereovo_rs as sv
from stereovo_rs import batch

BATCH = [sys.executable, "-c", "import sys; from stereovo_rs.batch import main; sys.exit(main(sys.argv[1:]))"]
RUN = [sys.executable, "-c", "import sys; from stereovo_rs._cli import main; main(sys.argv[1:])", "run"]
# Frames slow enough for a signal to land mid-run (every LK refinement runs 1000 iterations).
SLOW = "threads = 1\n[lk]\nmax_iterations = 1000\nepsilon = 0.0\n"


@pytest.fixture(scope="module")
def seq():
    return sv.synth.car(4)


def kitti(seq, d: Path) -> Path:
    sv.synth.write_kitti_sequence(seq, d)
    return d


def snapshot(root: Path, skip: Path | None = None) -> dict:
    """Every file and folder under `root` (but `skip`): its kind and, for a file, a digest."""
    out = {}
    for p in sorted(root.rglob("*")):
        if skip is not None and (p == skip or skip in p.parents):
            continue
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = "link:" + os.readlink(p)
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.blake2b(p.read_bytes(), digest_size=16).hexdigest()
    return out


def sentinels(d: Path) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / "keep.txt").write_text("a user's file\n")
    (d / "keep-dir").mkdir(exist_ok=True)
    (d / "keep-dir" / "inner.txt").write_text("inside a user's folder\n")


def slow_batch(seq, tmp_path: Path, names, started: str):
    """A batch of slow recordings on one worker, started in the background and waited for
    until `started` (a glob in its --out) appears: (sources, params file, out, process)."""
    srcs = [kitti(seq, tmp_path / n) for n in names]
    slow = tmp_path / "slow.toml"
    slow.write_text(SLOW)
    out = tmp_path / "out"
    p = subprocess.Popen([*BATCH, *map(str, srcs), "--out", str(out), "--workers", "1", "--params", str(slow)],
                         stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(out.glob(started)) and time.monotonic() < deadline:
        time.sleep(0.01)
    return srcs, slow, out, p


def batch_cli(*args, cwd=None):
    return subprocess.run([*BATCH, *map(str, args)], capture_output=True, text=True, cwd=cwd)


def test_sources_inside_out_and_out_inside_a_source_are_refused(seq, tmp_path):
    drives = tmp_path / "drives"
    for n in ("d1", "d2"):
        kitti(seq, drives / n)
    sentinels(tmp_path)
    before = snapshot(tmp_path)
    p = batch_cli(f"{drives}/*", "--out", drives)
    assert p.returncode == 2 and "lies inside --out" in p.stderr, p.stderr
    p = batch_cli(drives / "d1", "--out", drives / "d1" / "results")
    assert p.returncode == 2 and "lies inside the recording" in p.stderr, p.stderr
    assert snapshot(tmp_path) == before


def test_a_source_named_dotdot_is_named_after_the_folder_it_is(seq, tmp_path):
    k = kitti(seq, tmp_path / "K")
    sentinels(tmp_path)
    before = snapshot(tmp_path)
    p = batch_cli("..", "--out", "../../results", cwd=k / "image_0")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "results" / "K" / "trajectory.txt").is_file()
    assert snapshot(tmp_path, skip=tmp_path / "results") == before


@pytest.mark.parametrize("name", ["..", ".", "", "../x", "/abs", "a/b", "a\\b", "x\ny", ".hidden", "summary.csv"])
def test_a_bad_manifest_name_refuses_the_whole_manifest(seq, tmp_path, name):
    k = kitti(seq, tmp_path / "K")
    sentinels(tmp_path)
    man = tmp_path / "runs.toml"
    man.write_text(f"[[run]]\nsource = {json.dumps(str(k))}\n\n[[run]]\nsource = {json.dumps(str(k))}\nname = {json.dumps(name)}\n")
    before = snapshot(tmp_path)
    p = batch_cli("--manifest", man, "--out", tmp_path / "out")
    assert p.returncode == 2, p.stderr
    assert "[[run]] 2" in p.stderr and "name" in p.stderr, p.stderr
    assert snapshot(tmp_path) == before, "nothing was written, not even --out"


def test_csv_names_are_checked_and_deduplication_never_takes_a_name(seq, tmp_path):
    for n in ("seq1", "p/a", "q/a"):
        kitti(seq, tmp_path / n)
    mc = tmp_path / "runs.csv"
    # Saved by Excel: a byte-order mark before the header.
    mc.write_bytes(f"source,name\n{tmp_path / 'seq1'},a-2\n{tmp_path / 'p/a'},\n{tmp_path / 'q/a'},\n".encode("utf-8-sig"))
    assert [j.name for j in batch.plan(manifest=mc)] == ["a-2", "a", "a-3"]
    mc.write_text(f"source,name\n{tmp_path / 'seq1'},a\n{tmp_path / 'p/a'},a\n")
    with pytest.raises(batch.ManifestError, match="given to two recordings"):
        batch.plan(manifest=mc)
    mc.write_text(f"source,name\n{tmp_path / 'seq1'},../escape\n")
    with pytest.raises(batch.ManifestError, match="row 2.*path separator"):
        batch.plan(manifest=mc)
    mc.write_text(f"source,notes.txt\n{tmp_path / 'seq1'},x\n")
    with pytest.raises(batch.ManifestError, match="unknown column `notes.txt`"):
        batch.plan(manifest=mc)


def test_a_second_batch_on_the_same_out_is_refused_while_the_first_runs(seq, tmp_path):
    srcs, slow, out, first = slow_batch(seq, tmp_path, ("s1", "s2"), ".*.tmp-*")
    second = batch_cli(*srcs, "--out", out)
    assert second.returncode == 2 and "another stereovo batch" in second.stderr, second.stderr
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    rows = batch.read_summary(out)
    assert [r["status"] for r in rows] == ["ok", "ok"], "the first batch lost nothing"


def test_someone_elses_folder_is_refused_and_force_never_removes_its_files(seq, tmp_path):
    k = kitti(seq, tmp_path / "K")
    out = tmp_path / "mine"
    sentinels(out)
    (out / ".notes.tmp-2024").mkdir()
    (out / ".notes.tmp-2024" / "n.txt").write_text("notes\n")
    (out / "K").mkdir()
    (out / "K" / "thesis.tex").write_text("a folder named as the run\n")
    before = snapshot(out)
    p = batch_cli(k, "--out", out)
    assert p.returncode == 2 and "not a stereovo batch folder" in p.stderr, p.stderr
    assert snapshot(out) == before
    rows = batch.run([str(k)], out, force=True)
    assert rows[0]["status"] == "failed" and "not a stereovo result" in rows[0]["error"]
    after = snapshot(out)
    assert {k: v for k, v in after.items() if k in before} == before, "every file of the user's is as it was"
    # A batch folder of ours: a user's hidden folder in it survives the runs and clean-up.
    ours = tmp_path / "ours"
    batch.run([str(k)], ours)
    (ours / ".notes.tmp-2024").mkdir()
    (ours / ".K.tmp-1-deadbeef").mkdir()  # the pattern, but not ours: no marker inside
    batch.run([str(k)], ours, force=True)
    assert (ours / ".notes.tmp-2024").is_dir() and (ours / ".K.tmp-1-deadbeef").is_dir()


def test_replacing_an_earlier_result_removes_that_result_alone_and_a_corrupt_record_reruns(seq, tmp_path):
    k = kitti(seq, tmp_path / "K")
    out = tmp_path / "out"
    assert batch.run([str(k)], out)[0]["status"] == "ok"
    (out / "notes.txt").write_text("mine\n")
    (out / "K" / "run.json").write_text("{ not json")
    rows = batch.run([str(k)], out)
    assert rows[0]["status"] == "ok", rows
    assert json.loads((out / "K" / "run.json").read_text())["row"]["status"] == "ok"
    assert (out / "notes.txt").read_text() == "mine\n"
    assert batch.run([str(k)], out)[0]["status"] == "skipped"
    assert not [p for p in out.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def test_ctrl_c_stops_a_batch_marks_its_runs_not_done_and_exits_130(seq, tmp_path):
    srcs, slow, out, p = slow_batch(seq, tmp_path, ("s1", "s2", "s3"), ".*.tmp-*/trajectory.txt.partial")
    p.send_signal(signal.SIGINT)  # the batch alone: it must pass it on to its recordings
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "not done" in err
    rows = batch.read_summary(out)
    assert [r["status"] for r in rows] == ["interrupted"] * 3, rows
    assert not list(out.glob(".*.tmp-*")) and not (out / "s1").exists()
    # The same command finishes them.
    rows = batch.run([str(s) for s in srcs], out, params=slow, workers=2)
    assert [r["status"] for r in rows] == ["ok"] * 3


def test_a_run_name_with_mathtext_is_plain_text_in_the_report(seq, tmp_path):
    pytest.importorskip("matplotlib")
    k = kitti(seq, tmp_path / "K")
    man = tmp_path / "runs.toml"
    man.write_text(f"[[run]]\nsource = {json.dumps(str(k))}\nname = {json.dumps('math$_foo{$b')}\n")
    out = tmp_path / "out"
    rows = batch.run(out=out, manifest=man)
    assert rows[0]["status"] == "ok"
    assert "<img" in (out / "report.html").read_text()


# --- stereovo run ---------------------------------------------------------------------------


def test_run_outputs_never_replace_the_recordings_files(seq, tmp_path):
    k = kitti(seq, tmp_path / "K")
    image = sorted((k / "image_0").iterdir())[1]
    before = snapshot(k)
    for extra, what in [
        (["--out", k / "poses.txt"], "the ground truth"),
        (["--out", tmp_path / "e.txt", "--log", k / "calib.txt"], "the calibration"),
        (["--out", tmp_path / "e.txt", "--log", k / "times.txt"], "the frame times"),
        (["--out", image], "an image"),
        (["--out", tmp_path / "e.txt", "--log", tmp_path / "e.txt"], "the same file"),
    ]:
        p = subprocess.run([*RUN, str(k), *map(str, extra)], capture_output=True, text=True)
        assert p.returncode == 1 and what in p.stderr, (extra, p.stderr)
    assert snapshot(k) == before
    assert not (tmp_path / "e.txt").exists() and not (tmp_path / "e.txt.partial").exists()


def test_run_never_writes_through_a_planted_symbolic_link(seq, tmp_path):
    k = kitti(seq, tmp_path / "K")
    victim = tmp_path / "victim" / "important.txt"
    victim.parent.mkdir()
    victim.write_text("keep\n")
    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "est.txt.partial").symlink_to(victim)
    for extra in ([], ["--resume"]):
        p = subprocess.run([*RUN, str(k), "--out", str(shared / "est.txt"), *extra], capture_output=True, text=True)
        assert p.returncode == 1, p.stderr
    assert victim.read_text() == "keep\n"


def test_ctrl_c_on_the_wheels_run_keeps_the_partial_and_resume_finishes(seq, tmp_path):
    k = kitti(seq, tmp_path / "K")
    slow = tmp_path / "slow.toml"
    slow.write_text(SLOW)
    out = tmp_path / "est.txt"
    p = subprocess.Popen([*RUN, str(k), "--out", str(out), "--params", str(slow)], stderr=subprocess.PIPE, text=True)
    partial = tmp_path / "est.txt.partial"
    deadline = time.monotonic() + 60
    while not partial.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "--resume" in err and "Traceback" not in err, err
    q = subprocess.run([*RUN, str(k), "--out", str(out), "--params", str(slow), "--resume"], capture_output=True, text=True)
    assert q.returncode == 0, q.stderr
    assert len(out.read_text().splitlines()) == 4


def test_no_batch_file_is_written_through_a_link_planted_in_out(seq, tmp_path):
    k = kitti(seq, tmp_path / "K")
    out = tmp_path / "shared"
    assert batch.run([str(k)], out)[0]["status"] == "ok"
    victim = tmp_path / "victim.txt"
    victim.write_text("keep\n")
    for name in (".summary.csv.tmp", ".report.html.tmp", ".stereovo-batch.tmp"):
        (out / name).symlink_to(victim)
    batch.run([str(k)], out, force=True)
    assert victim.read_text() == "keep\n"
    assert batch.read_summary(out)[0]["status"] == "ok"
