"""`stereovo batch`: many recordings, each run exactly as `stereovo run SOURCE` runs it, on a
local pool of processes (the default) or as Ray tasks (`--ray`), into one output folder.

For each recording, `OUT/<name>/` holds `trajectory.txt` (KITTI), `trajectory.tum`
(TUM, the recording's own times), `frames.csv` (the per-frame log), `params.toml`,
`metrics.json` and `ground_truth.txt` (the ground truth associated with the frames, in camera
0's frame) when ground truth is found (a KITTI `poses.txt` in the recording's folder, beside
its image folders; an ASL folder's `mav0/state_groundtruth_estimate0/data.csv`, turned into
cam0's poses through its `T_BS`; or the manifest's `gt`: KITTI, TUM or EuRoC) and `run.json` (parameters, version, the
source's content digest, the engine, the summary row). `OUT/summary.csv` has one row per
recording and `OUT/report.html` a sortable table with a top view of each path (with
`[plot]`).

Each recording's `stereovo run` is a process of its own, so that one that crashes or is
killed is a `failed` row and the batch goes on. Results go to a temporary folder renamed into
place when complete, and a recording whose `run.json` matches the same inputs, parameters and
version is `skipped` (its earlier row kept) unless `force`; a `run.json` that cannot be read
counts as not done.

What a batch writes, and nothing else:
- A run's name is one plain path component (`valid_name`): not empty, not `.` or `..`, no
  leading `.`, no `/`, `\\` or control character, and not `summary.csv` or `report.html`. A
  manifest with a bad or repeated name is refused whole, before anything runs. A name derived
  from a source is its folder's (or file's stem's) name, resolved (so `..` names the folder it
  is), `mav0` replaced by its parent's, characters other than letters, digits, `-`, `_` and `.`
  replaced by `_`, leading dots dropped; de-duplication adds `-2`, `-3`, ... skipping every name
  already taken.
- `OUT` is locked while a batch runs (`OUT/.stereovo-batch.lock`); a second batch on it is
  refused. An existing, non-empty `OUT` that is not a batch folder (no `.stereovo-batch` marker
  and no `summary.csv` of a batch) is refused unless `force`.
- No source, calibration or ground truth may lie inside `OUT`, and `OUT` may not lie inside a
  source.
- A result is moved into place only at `OUT/<name>`, checked to resolve inside `OUT`; an existing
  `OUT/<name>` is replaced only when it is an earlier result (it has a `run.json`), and then that
  folder alone is removed. Temporary folders are named by the batch's process and a random
  part, and clean-up removes only the batch's own (and, under the lock, those of an earlier
  batch that died, which carry its marker file).

`force` re-runs recordings whose results match and accepts a non-empty `OUT` that is not a
batch folder; it never removes or overwrites anything the batch did not write (a `<name>`
that is not a stereovo result stays, and its row fails, as do a foreign `summary.csv` or
`report.html`).

Ctrl-C stops the batch: the running recordings stop within a frame (their partial results are
discarded), their rows say `interrupted`, `summary.csv` is written and the exit code is 130.
"""

from __future__ import annotations

import argparse
import csv
import ctypes
import errno
import fcntl
import glob
import hashlib
import html
import io
import json
import logging
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
import unicodedata
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Union

import numpy as np

log = logging.getLogger("stereovo.batch")

COLUMNS = [
    "name",
    "source",
    "status",
    "frames",
    "ok_frames",
    "path_length",
    "final_drift_pct",
    "rpe_r_deg",
    "seg_t_pct",
    "seg_r_deg_per_m",
    "seconds",
    "error",
]

_PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class Job:
    """One recording of a batch: where it is, what it is called, and how to run it."""

    source: str
    name: str
    calib: Optional[str] = None
    gt: Optional[str] = None
    overrides: Dict[str, Any] = field(default_factory=dict)


# --- sources and manifests -------------------------------------------------------------------


def _expand(pattern: str, base: Path) -> List[str]:
    """A path or glob (relative to `base`); a pattern that matches nothing is kept as given, so
    that it becomes a failed row naming it rather than disappearing."""
    p = pattern if os.path.isabs(pattern) else str(base / pattern)
    if glob.has_magic(p):
        hits = sorted(glob.glob(p))
        return [h.rstrip("/") for h in hits] if hits else [pattern]
    return [pattern if os.path.isabs(pattern) or base == Path(".") else p]


# The batch's own files in OUT, which no run may be named.
RESERVED_NAMES = ("summary.csv", "report.html")
MARKER = ".stereovo-batch"
LOCK = ".stereovo-batch.lock"
# Inside a temporary result folder: whose it is (a batch that died leaves it behind).
TMP_MARK = ".stereovo-tmp"
_MANIFEST_KEYS = ("source", "name", "calib", "gt", "params")


class ManifestError(ValueError):
    """A manifest refused as a whole: the message names the file, the entry and the rule."""


def name_problem(name: Any) -> Optional[str]:
    """Why `name` cannot name a run's folder in OUT (one plain path component), or None."""
    if not isinstance(name, str):
        return f"must be a string, got {type(name).__name__}"
    if name == "":
        return "is empty"
    if name in (".", ".."):
        return f"is `{name}`, which is not a folder of its own"
    if "/" in name or "\\" in name:
        return "contains a path separator (`/` or `\\`): a name is one folder inside --out"
    if any(unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp") for c in name):
        return "contains a control character"
    if name.startswith("."):
        return "starts with `.` (hidden names are the batch's own temporary files)"
    if name in RESERVED_NAMES:
        return f"is the batch's own `{name}`"
    if len(name.encode("utf-8", "surrogateescape")) > 255:
        return "is longer than 255 bytes"
    return None


def valid_name(name: Any) -> bool:
    """True when `name` is one plain path component that a run may be called (see
    `name_problem`)."""
    return name_problem(name) is None


def _param_columns() -> List[str]:
    from . import Params

    return [f for f in Params.field_names() if "." in f]


def _overrides_from_flat(row: Mapping[str, str], where: str = "") -> Dict[str, Any]:
    """CSV columns named `section.field` as nested overrides, values parsed as TOML scalars;
    a column that is neither a manifest key nor a known parameter is refused by name."""
    known = set(_param_columns())
    out: Dict[str, Any] = {}
    for k, v in row.items():
        if k is None:
            raise ManifestError(f"{where}: more values than columns")
        if k in _MANIFEST_KEYS:
            continue
        if k not in known:
            raise ManifestError(
                f"{where}: unknown column `{k}` (columns: {', '.join(_MANIFEST_KEYS[:4])}, and "
                f"parameters as `section.field`, e.g. `stereo.max_disparity`; "
                f"`stereovo params` lists them)")
        if v is None or v.strip() == "":
            continue
        section, key = k.split(".", 1)
        try:
            value = tomllib.loads(f"v = {v}")["v"]
        except tomllib.TOMLDecodeError:
            value = v
        out.setdefault(section, {})[key] = value
    return out


def load_manifest(path: _PathLike) -> List[Job]:
    """Reads a manifest: TOML (`[[run]]` tables with `source` and optional `name`,
    `calib`, `gt` and a `[run.params]` table of overrides) or CSV (columns `source`,
    optional `name`, `calib`, `gt`, and `section.field` columns as overrides; UTF-8, with or
    without a byte-order mark). Relative paths are relative to the manifest; sources may be
    globs. A bad entry (no source, an unknown key or column, a bad name) refuses the whole
    manifest with a `ManifestError` naming the entry."""
    path = Path(path)
    base = path.parent
    entries: List[Dict[str, Any]] = []
    if path.suffix.lower() == ".csv":
        with path.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            for row in reader:
                where = f"{path}: row {reader.line_num}"
                entries.append(
                    {
                        "source": row.get("source", ""),
                        "name": row.get("name") or None,
                        "calib": row.get("calib") or None,
                        "gt": row.get("gt") or None,
                        "params": _overrides_from_flat(row, where),
                        "_where": where,
                    }
                )
    else:
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8-sig"))
        except tomllib.TOMLDecodeError as e:
            raise ManifestError(f"{path}: {e}") from e
        runs = doc.get("run", [])
        if not isinstance(runs, list):
            raise ManifestError(f"{path}: `run` must be an array of tables ([[run]])")
        for i, r in enumerate(runs):
            where = f"{path}: [[run]] {i + 1}"
            if not isinstance(r, dict):
                raise ManifestError(f"{where}: must be a table")
            unknown = [k for k in r if k not in _MANIFEST_KEYS]
            if unknown:
                raise ManifestError(f"{where}: unknown key `{unknown[0]}` (keys: {', '.join(_MANIFEST_KEYS)})")
            for k in ("source", "name", "calib", "gt"):
                if k in r and not isinstance(r[k], str):
                    raise ManifestError(f"{where}: `{k}` must be a string")
            if "params" in r and not isinstance(r["params"], dict):
                raise ManifestError(f"{where}: `params` must be a table ([run.params])")
            entries.append(dict(r, _where=where))
    jobs: List[Job] = []
    for e in entries:
        where = e["_where"]
        src = e.get("source")
        if not src:
            raise ManifestError(f"{where}: no `source`")
        name = e.get("name")
        if name is not None:
            why = name_problem(name)
            if why is not None:
                raise ManifestError(f"{where}: name {name!r} {why}; a name is one plain folder name inside --out")

        def rel(v: Optional[str]) -> Optional[str]:
            return None if v is None else (v if os.path.isabs(v) else str(base / v))

        hits = _expand(str(src), base)
        if name is not None and len(hits) > 1:
            raise ManifestError(f"{where}: name {name!r} given to a glob that matches {len(hits)} recordings; "
                                f"leave the name out (each is named after its folder) or list them one by one")
        for h in hits:
            jobs.append(Job(h, name or "", rel(e.get("calib")), rel(e.get("gt")), dict(e.get("params") or {})))
    return jobs


def derived_name(source: str) -> str:
    """The name a source gives its run: its folder's name (or a file's stem), the path resolved
    first (`..` names the folder it is), `mav0` replaced by its parent's, characters other
    than letters, digits, `-`, `_` and `.` replaced by `_`, leading dots dropped; `recording`
    when nothing is left. Always a valid name."""
    p = Path(os.path.abspath(source.rstrip("/") or "/"))
    try:
        p = p.resolve()
    except OSError:
        pass
    stem = p.name if p.is_dir() or not p.suffix else p.stem
    if stem in ("mav0", "") and p.parent.name:
        stem = p.parent.name
    name = "".join(c if (c.isascii() and c.isalnum()) or c in "-_." else "_" for c in stem).lstrip(".")
    if not valid_name(name):
        name = "recording"
    return name


def plan(sources: Sequence[_PathLike] = (), manifest: Optional[_PathLike] = None) -> List[Job]:
    """The jobs of a batch: the sources (paths or globs) and the manifest's entries, named as
    given or after their folders or files (`derived_name`). A name given twice refuses the
    batch; a derived name already taken gets `-2`, `-3`, ..., the first not taken."""
    jobs = [Job(s, "") for src in sources for s in _expand(str(src), Path("."))]
    if manifest is not None:
        jobs += load_manifest(manifest)
    taken: Dict[str, str] = {}
    for j in jobs:
        if j.name:
            if j.name in taken:
                raise ManifestError(f"name {j.name!r} is given to two recordings ({taken[j.name]} and {j.source})")
            taken[j.name] = j.source
    named = []
    for j in jobs:
        name = j.name
        if not name:
            base = derived_name(j.source)
            name, k = base, 1
            while name in taken:
                k += 1
                name = f"{base}-{k}"
            taken[name] = j.source
        named.append(Job(j.source, name, j.calib, j.gt, j.overrides))
    return named


# --- parameters ------------------------------------------------------------------------------


def _merge(a: Dict[str, Any], b: Mapping[str, Any]) -> Dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as a TOML value")


def _to_toml(d: Mapping[str, Any]) -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, Mapping)]
    for k, v in d.items():
        if isinstance(v, Mapping):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def resolved_params(params: Optional[_PathLike], overrides: Mapping[str, Any], threads: int) -> str:
    """The parameter file one recording runs with: the defaults, then `params`, then the
    recording's overrides and `threads`, validated by the core (the error names the field)."""
    from . import Params

    base = Params.from_file(str(params)) if params is not None else Params()
    d = _merge(tomllib.loads(base.to_toml()), overrides)
    d["threads"] = threads
    text = _to_toml(d)
    Params.from_toml(text)
    return text


# --- one recording ---------------------------------------------------------------------------


def _digest(source: str) -> str:
    """BLAKE2b of a source's content: a file's bytes, or a folder's files (relative path and
    bytes, in sorted order)."""
    h = hashlib.blake2b(digest_size=16)
    p = Path(source)
    files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else []
    if not files:
        raise FileNotFoundError(f"no such recording: {source}")
    for q in files:
        h.update(str(q.relative_to(p) if p.is_dir() else q.name).encode() + b"\0")
        with q.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _version() -> str:
    from . import __version__

    return __version__


def _find_gt(job: Job) -> Optional[Path]:
    if job.gt:
        return Path(job.gt)
    src = Path(job.source)
    for cand in (
        src / "poses.txt",
        src / "mav0" / "state_groundtruth_estimate0" / "data.csv",
        src / "state_groundtruth_estimate0" / "data.csv",
    ):
        if cand.is_file():
            return cand
    return None


def _read_log(path: Path) -> List[str]:
    with path.open(newline="") as f:
        return [row["status"] for row in csv.DictReader(f)]


def _metrics(gt_path: Path, est: np.ndarray, times: np.ndarray, d: Path) -> Dict[str, Any]:
    """Ground truth associated with the estimate as `stereovo eval` does (a KITTI file pose by
    pose; a TUM file or EuRoC's ground truth by nearest time, within 10 ms), written to
    `d/ground_truth.txt` in camera 0's frame, and the metrics."""
    from . import evaluate, load_ground_truth, save_trajectory

    gt, gt_t = load_ground_truth(str(gt_path))
    if gt_t is not None:  # timestamped: associate by time
        idx = np.clip(np.searchsorted(gt_t, times), 1, len(gt_t) - 1)
        idx = np.where(np.abs(gt_t[idx - 1] - times) <= np.abs(gt_t[idx] - times), idx - 1, idx)
        keep = np.abs(gt_t[idx] - times) <= 0.01
        if keep.sum() < 2:
            raise ValueError(f"{gt_path}: fewer than 2 ground-truth poses within 10 ms of the frames' times")
        g, e = gt[idx[keep]], est[keep]
        g = np.linalg.inv(g[0]) @ g
        e = np.linalg.inv(e[0]) @ e
    else:
        n = min(len(gt), len(est))
        g, e = gt[:n], est[:n]
    save_trajectory(str(d / "ground_truth.txt"), g)
    ev = evaluate(g, e)
    return {
        "ground_truth": str(gt_path),
        "frames": int(ev.frames),
        "path_length": ev.path_length,
        "final_drift_pct": ev.final_drift_percent,
        "final_rotation_error_deg": ev.final_rotation_error_deg,
        "rpe_r_deg": ev.mean_rpe_rotation_deg,
        "rpe_t": ev.mean_rpe_translation,
        "ate_rmse": ev.ate_rmse,
        "seg_t_pct": ev.kitti_translation_percent,
        "seg_r_deg_per_m": ev.kitti_rotation_deg_per_m,
    }


def _identity(job: Job, params_text: str, digest: str) -> Dict[str, Any]:
    """What makes two runs of a recording the same run."""
    return {
        "source": job.source,
        "calib": job.calib,
        "gt": job.gt,
        "params": params_text,
        "version": _version(),
        "digest": digest,
    }


def _load_prctl() -> Optional[Any]:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


# Resolved once here: the child calls it between fork and exec, where loading a library could
# wait on a lock another thread held at the fork.
_PRCTL = _load_prctl()


def _die_with_parent() -> None:
    """In the child: SIGKILL when the process that started it (a Ray worker, or this batch)
    dies, so that a killed worker leaves no recording running behind it (Linux)."""
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class _Children:
    """The `stereovo run` processes a local batch has running, so that Ctrl-C reaches each of
    them (a SIGINT sent to the batch alone does not reach its children) and no new one starts."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.procs: set = set()
        self.stopped = False

    def start(self, argv: List[str]) -> Optional[subprocess.Popen]:
        with self.lock:
            if self.stopped:
                return None
            p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 preexec_fn=_die_with_parent)
            self.procs.add(p)
            return p

    def done(self, p: subprocess.Popen) -> None:
        with self.lock:
            self.procs.discard(p)

    def interrupt(self) -> None:
        with self.lock:
            self.stopped = True
            for p in self.procs:
                try:
                    p.send_signal(signal.SIGINT)
                except OSError:
                    pass


def _read_run_json(path: Path) -> Optional[Dict[str, Any]]:
    """An earlier result's record, or None when it is missing or cannot be read (then the
    recording counts as not done, and runs again)."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _is_result(d: Path) -> bool:
    """An earlier batch result: a real folder (no link) with its `run.json`."""
    return d.is_dir() and not d.is_symlink() and (d / "run.json").is_file()


def _inside(child: Path, parent: Path) -> bool:
    try:
        child.relative_to(parent)
        return True
    except ValueError:
        return False


def run_job(job: Dict[str, Any], children: Optional[_Children] = None) -> Dict[str, Any]:
    """Runs one recording (a dict of `Job` fields plus `out`, `params`, `threads`,
    `force`, `engine`) and returns its summary row. Never raises for the recording's own
    errors: they are the row's `error`."""
    j = Job(job["source"], job["name"], job.get("calib"), job.get("gt"), job.get("overrides") or {})
    out = Path(job["out"]).resolve()
    row: Dict[str, Any] = {c: "" for c in COLUMNS}
    row.update(name=j.name, source=j.source, status="failed")
    t0 = time.monotonic()
    tmp: Optional[Path] = None
    try:
        why = name_problem(j.name)
        if why is not None:
            raise ValueError(f"name {j.name!r} {why}")
        final = out / j.name
        if final.parent.resolve() != out:
            raise ValueError(f"{final} does not lie inside {out}")
        params_text = resolved_params(job.get("params"), j.overrides, int(job.get("threads", 1)))
        # Results do not depend on the thread count: a run on other threads is the same run.
        ident = _identity(j, resolved_params(job.get("params"), j.overrides, 1), _digest(j.source))
        if final.exists() or final.is_symlink():
            if not _is_result(final):
                raise ValueError(f"{final} exists and is not a stereovo result: it is left as it is "
                                 f"(name the run otherwise, or move it)")
            prev = _read_run_json(final / "run.json")
            if not job.get("force") and prev is not None and prev.get("identity") == ident \
                    and isinstance(prev.get("row"), dict) and prev["row"].get("status") == "ok":
                r = dict(prev["row"])
                r["status"] = "skipped"
                return r
        tmp = out / f".{j.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        (tmp / TMP_MARK).write_text(f"{os.getpid()}\n")
        (tmp / "params.toml").write_text(params_text)
        argv = [sys.executable, "-c", "import sys; from stereovo_rs._cli import main; main(sys.argv[1:])", "run", j.source, "--out", str(tmp / "trajectory.txt"),
                "--log", str(tmp / "frames.csv"), "--params", str(tmp / "params.toml"), "--quiet"]
        if j.calib:
            argv += ["--calib", j.calib]
        if children is None:
            p = subprocess.run(argv, capture_output=True, text=True, preexec_fn=_die_with_parent)
            code, err = p.returncode, p.stderr
        else:
            proc = children.start(argv)
            if proc is None:
                row.update(status="interrupted", error="interrupted before it started; run the batch again to finish it")
                return row
            try:
                _, err = proc.communicate()
                code = proc.returncode
            finally:
                children.done(proc)
        if code in (130, -signal.SIGINT):
            row.update(status="interrupted", error="interrupted (Ctrl-C); run the batch again to finish it",
                       seconds=round(time.monotonic() - t0, 3))
            return row
        if code != 0:
            why = f"killed by signal {-code}" if code < 0 else f"exit code {code}"
            lines = [ln for ln in (err or "").splitlines() if ln.strip()]
            raise RuntimeError(f"stereovo run failed ({why}): " + (lines[-1] if lines else "no message"))
        _finish(j, tmp, row)
        row.update(status="ok", seconds=round(time.monotonic() - t0, 3))
        (tmp / "run.json").write_text(json.dumps({"identity": ident, "engine": job.get("engine", "local"),
                                                  "host": os.uname().nodename, "row": row}, indent=1))
        (tmp / TMP_MARK).unlink()
        if final.exists() or final.is_symlink():
            # Only an earlier result is replaced, and only it is removed: moved aside under a
            # name of this batch's own, the new one renamed into place, then the old removed.
            if not _is_result(final):
                raise ValueError(f"{final} appeared during the run and is not a stereovo result: left as it is")
            old = out / f".{j.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            os.rename(final, old)
            os.rename(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, final)
        tmp = None
    except Exception as e:  # noqa: BLE001 - a recording's failure is its row, not the batch's
        row.update(status="failed", error=str(e).replace("\n", " "), seconds=round(time.monotonic() - t0, 3))
    finally:
        if tmp is not None and tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
    return row


def _finish(j: Job, d: Path, row: Dict[str, Any]) -> None:
    """The TUM trajectory (the recording's times), the row's counts and the metrics."""
    from . import load_trajectory, open_recording, save_trajectory

    est = load_trajectory(str(d / "trajectory.txt"))
    rec = open_recording(j.source, calib=j.calib)
    times = np.asarray(rec.times, dtype=np.float64)
    if len(times) >= len(est):
        times = times[: len(est)]
    else:  # fewer times than frames cannot happen for a recording run whole; keep the index
        times = np.arange(len(est), dtype=np.float64)
    save_trajectory(str(d / "trajectory.tum"), est, "tum", times.tolist())
    statuses = _read_log(d / "frames.csv")
    steps = np.linalg.norm(np.diff(est[:, :3, 3], axis=0), axis=1)
    row.update(frames=len(est), ok_frames=sum(s in ("ok", "repeated") for s in statuses), path_length=round(float(steps.sum()), 6))
    gt = _find_gt(j)
    if gt is not None:
        m = _metrics(gt, est, times, d)
        (d / "metrics.json").write_text(json.dumps(m, indent=1))
        for k in ("final_drift_pct", "rpe_r_deg", "seg_t_pct", "seg_r_deg_per_m"):
            v = m[k]
            row[k] = "" if v is None or (isinstance(v, float) and math.isnan(v)) else round(float(v), 6)


# --- engines ---------------------------------------------------------------------------------


class _Progress:
    """One line: recordings done and failed of the total, and the ETA."""

    def __init__(self, total: int, stream: Any = None) -> None:
        self.total, self.done, self.failed = total, 0, 0
        self.t0 = time.monotonic()
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.lock = threading.Lock()

    def update(self, row: Mapping[str, Any]) -> None:
        with self.lock:
            self.done += 1
            self.failed += row["status"] == "failed"
            el = time.monotonic() - self.t0
            eta = el / self.done * (self.total - self.done)
            width = 30
            fill = int(width * self.done / max(self.total, 1))
            line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} done, {self.failed} failed, "
                    f"elapsed {el:.0f} s, ETA {eta:.0f} s")
            if self.tty:
                self.stream.write("\r" + line + ("\n" if self.done == self.total else ""))
            else:
                self.stream.write(line + "\n")
            self.stream.flush()


def _ray_engine(address: str, workers: Optional[int], threads: int, retries: int) -> Callable[[List[Dict[str, Any]], Callable[[Dict[str, Any]], None]], List[Dict[str, Any]]]:
    try:
        import ray
    except ImportError as e:
        raise ImportError("--ray needs Ray: pip install 'stereovo-rs[ray]'") from e

    def engine(jobs: List[Dict[str, Any]], done: Callable[[Dict[str, Any]], None]) -> List[Dict[str, Any]]:
        started = False
        if not ray.is_initialized():
            if address == "local":
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
            started = True
        try:
            task = ray.remote(num_cpus=threads, max_retries=retries, retry_exceptions=False)(run_job)
            pending = {task.remote(dict(j, engine=f"ray:{address}")): j for j in jobs}
            rows = {}
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    j = pending.pop(ref)
                    try:
                        r = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 - retries exhausted: the row says why
                        r = {c: "" for c in COLUMNS}
                        r.update(name=j["name"], source=j["source"], status="failed", error=f"ray: {type(e).__name__}: {e}".replace("\n", " ")[:500])
                    rows[j["name"]] = r
                    done(r)
            return [rows[j["name"]] for j in jobs]
        finally:
            if started:
                ray.shutdown()

    return engine


def run(
    sources: Sequence[_PathLike] = (),
    out: _PathLike = "batch",
    *,
    manifest: Optional[_PathLike] = None,
    params: Optional[_PathLike] = None,
    workers: Optional[int] = None,
    ray: Optional[str] = None,
    threads_per_run: int = 1,
    force: bool = False,
    retries: int = 2,
    progress: Any = None,
) -> List[Dict[str, Any]]:
    """Runs every recording of `sources` and `manifest` into `out` (see the module's text) and
    returns the summary rows, in the order of the jobs. `workers` processes (default: the
    cores divided by `threads_per_run`) on this machine, or Ray tasks of `threads_per_run`
    CPUs each when `ray` is `"local"` (a Ray instance of `workers` CPUs started here) or a
    cluster's address. A killed Ray worker's task is retried up to `retries` times."""
    jobs = plan(sources, manifest)
    if not jobs:
        raise ValueError("no recordings: give sources or a manifest")
    if threads_per_run < 1:
        raise ValueError("threads_per_run must be at least 1")
    if workers is None:
        workers = max(1, (os.cpu_count() or 1) // threads_per_run)
    if workers < 1:
        raise ValueError("workers must be at least 1")
    outp = Path(out)
    _check_places(jobs, outp)
    _check_out(outp, force)
    # Check the parameter file once, before anything runs: an error here is the user's, not a
    # recording's.
    resolved_params(params, {}, threads_per_run)
    outp.mkdir(parents=True, exist_ok=True)
    with _Lock(outp):
        if not os.path.lexists(outp / MARKER):
            _write_atomic(outp / MARKER, json.dumps({"stereovo": _version(), "created": time.time()}) + "\n")
        _remove_stale(outp)
        payload = [
            dict(asdict(j), out=str(outp.resolve()), params=None if params is None else str(Path(params).resolve()),
                 threads=threads_per_run, force=force, engine="local")
            for j in jobs
        ]
        bar = _Progress(len(jobs), progress)

        def done(r: Dict[str, Any]) -> None:
            log.info("%s: %s%s", r["name"], r["status"], f" ({r['error']})" if r.get("error") else "")
            bar.update(r)

        t0 = time.monotonic()
        interrupted = False
        if ray is None:
            children = _Children()
            ex = ThreadPoolExecutor(max_workers=workers)
            futs = [ex.submit(run_job, j, children) for j in payload]
            for f in futs:
                f.add_done_callback(lambda f: None if f.cancelled() else done(f.result()))
            try:
                for f in futs:
                    f.result()
            except KeyboardInterrupt:
                interrupted = True
                children.interrupt()
            ex.shutdown(wait=True, cancel_futures=True)
            rows = [f.result() if not f.cancelled() else _interrupted_row(j) for f, j in zip(futs, payload)]
        else:
            try:
                rows = _ray_engine(ray, workers, threads_per_run, retries)(payload, done)
            except KeyboardInterrupt:
                interrupted = True
                # A recording that finished has its row in its result's run.json.
                rows = [((_read_run_json(outp / j["name"] / "run.json") or {}).get("row") or _interrupted_row(j))
                        for j in payload]
        write_summary(outp, rows)
        write_report(outp, rows)
    log.info("%d recordings in %.1f s: %d failed", len(rows), time.monotonic() - t0, sum(r["status"] == "failed" for r in rows))
    if interrupted:
        raise BatchInterrupted(rows)
    return rows


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a batch; `rows` are its summary rows (`interrupted` where a recording did
    not finish), already written to `summary.csv`."""

    def __init__(self, rows: List[Dict[str, Any]]) -> None:
        super().__init__("batch interrupted")
        self.rows = rows


def _interrupted_row(job: Mapping[str, Any]) -> Dict[str, Any]:
    r: Dict[str, Any] = {c: "" for c in COLUMNS}
    r.update(name=job["name"], source=job["source"], status="interrupted",
             error="interrupted (Ctrl-C) before it finished; run the batch again to finish it")
    return r


def _check_places(jobs: Sequence[Job], out: Path) -> None:
    """No input of a run inside OUT, and OUT inside no source: a result folder could otherwise
    land on, or be removed with, what the batch reads."""
    o = out.resolve()
    for j in jobs:
        for what, p in (("source", j.source), ("calibration", j.calib), ("ground truth", j.gt)):
            if not p:
                continue
            q = Path(p).resolve()
            if _inside(q, o):
                raise ValueError(f"the {what} {p} lies inside --out {out}: results there could replace it; "
                                 f"give an --out outside the recordings")
        src = Path(j.source).resolve()
        if src.is_dir() and _inside(o, src):
            raise ValueError(f"--out {out} lies inside the recording {j.source}: give an --out outside it")


def _is_batch_folder(out: Path) -> bool:
    if (out / MARKER).is_file():
        return True
    summary = out / "summary.csv"
    try:
        with summary.open(newline="") as f:
            return next(csv.reader(f), None) == COLUMNS
    except OSError:
        return False


def _check_out(out: Path, force: bool) -> None:
    """OUT is a new or empty folder, or an earlier batch's; someone else's folder only with
    `force`, and even then no file of its own is overwritten."""
    if out.is_symlink() and not out.is_dir():
        raise ValueError(f"--out {out} is a broken symbolic link")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file: give a folder")
    if not out.is_dir() or not any(out.iterdir()) or _is_batch_folder(out):
        return
    if not force:
        raise ValueError(f"--out {out} is a folder with files that is not a stereovo batch folder: give a new "
                         f"or empty folder, or --force to add the results beside its files (none of which "
                         f"a batch removes or overwrites)")
    for own in ("summary.csv", "report.html", LOCK):
        if (out / own).exists():
            raise ValueError(f"--out {out} already has a {own} that is not a batch's: it would be overwritten; "
                             f"give another --out")


class _Lock:
    """An exclusive lock on OUT for one batch (flock on `OUT/.stereovo-batch.lock`, released
    when the batch ends or dies); a second batch on the same OUT is refused at once."""

    def __init__(self, out: Path) -> None:
        self.path = out / LOCK
        self.fd = -1

    def __enter__(self) -> "_Lock":
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.pread(self.fd, 64, 0).decode(errors="replace").strip()
            os.close(self.fd)
            if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise ValueError(f"another stereovo batch{f' (pid {holder})' if holder else ''} is writing to "
                                 f"{self.path.parent}: wait for it to end, or give another --out") from None
            raise
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)
        return self

    def __exit__(self, *exc: Any) -> None:
        os.ftruncate(self.fd, 0)
        os.close(self.fd)


_STALE = re.compile(r"^\..+\.(tmp|old)-[0-9]+-[0-9a-f]{8}$")


def _remove_stale(out: Path) -> None:
    """Under the lock: the temporary folders of an earlier batch on OUT that died (the name
    pattern this module makes, and inside either its marker file or a moved-aside result)."""
    for d in out.iterdir():
        if not _STALE.match(d.name) or d.is_symlink() or not d.is_dir():
            continue
        kind = d.name.rsplit("-", 2)[0].rsplit(".", 1)[1]
        if (kind == "tmp" and (d / TMP_MARK).is_file()) or (kind == "old" and (d / "run.json").is_file()):
            shutil.rmtree(d, ignore_errors=True)


# --- outputs ---------------------------------------------------------------------------------


def _write_atomic(path: Path, text: str) -> Path:
    """`text` into `path` through a fresh temporary file beside it (created exclusively, so a
    symbolic link planted in OUT is never written through), renamed over `path`."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_summary(out: Path, rows: Iterable[Mapping[str, Any]]) -> Path:
    """`summary.csv`, one row per recording, written to a temporary name and renamed."""
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return _write_atomic(out / "summary.csv", buf.getvalue())


def read_summary(path: _PathLike) -> List[Dict[str, str]]:
    """The rows of a `summary.csv` (or of the `summary.csv` in a batch folder)."""
    p = Path(path)
    if p.is_dir():
        p = p / "summary.csv"
    with p.open(newline="") as f:
        return list(csv.DictReader(f))


def _plot_png(d: Path) -> Optional[str]:
    import base64

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import load_trajectory

    est_p = d / "trajectory.txt"
    if not est_p.is_file():
        return None
    est = load_trajectory(str(est_p))
    fig, ax = plt.subplots(figsize=(3.2, 3.2), dpi=80)
    gt_p = d / "ground_truth.txt"
    if gt_p.is_file():
        gt = load_trajectory(str(gt_p))
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], "-", color="0.6", label="ground truth")
    ax.plot(est[:, 0, 3], est[:, 2, 3], "-", color="tab:blue", label="stereovo")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(d.name, fontsize=9, parse_math=False)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="best")
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def write_report(out: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """`report.html`: the summary as a sortable table (click a heading) and a top view (x, z) of
    each recording's path beside its ground truth, when matplotlib (`[plot]`) is installed."""
    try:
        import matplotlib  # noqa: F401

        plots: Optional[Dict[str, Optional[str]]] = {str(r["name"]): _plot_png(out / str(r["name"])) for r in rows}
    except ImportError:
        plots = None
    e = html.escape
    head = "".join(f"<th onclick='s({i})'>{e(c)}</th>" for i, c in enumerate(COLUMNS))
    body = "".join(
        "<tr class='%s'>" % e(str(r["status"])) + "".join(f"<td>{e(str(r.get(c, '')))}</td>" for c in COLUMNS) + "</tr>"
        for r in rows
    )
    if plots is None:
        figs = "<p>The plots need matplotlib: <code>pip install 'stereovo-rs[plot]'</code>. This report was written without them.</p>"
    else:
        figs = "".join(
            f"<figure><img alt='{e(n)}' src='data:image/png;base64,{p}'></figure>" for n, p in plots.items() if p
        )
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>stereovo batch</title>
<style>body{{font-family:sans-serif}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px;font-size:13px}}
th{{cursor:pointer;background:#eee}}tr.failed{{background:#fdd}}figure{{display:inline-block;margin:4px}}</style>
<script>function s(c){{const t=document.getElementById('t'),b=t.tBodies[0],r=[...b.rows];
const d=t.dataset.c==c&&t.dataset.d!='1';t.dataset.c=c;t.dataset.d=d?'1':'0';
r.sort((x,y)=>{{const a=x.cells[c].innerText,z=y.cells[c].innerText,na=parseFloat(a),nz=parseFloat(z);
const v=(!isNaN(na)&&!isNaN(nz))?na-nz:a.localeCompare(z);return d?-v:v}});r.forEach(x=>b.appendChild(x))}}</script>
</head><body><h1>stereovo batch</h1><p>{len(rows)} recordings, {sum(r['status'] == 'failed' for r in rows)} failed.</p>
<table id="t"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{figs}</body></html>
"""
    return _write_atomic(out / "report.html", page)


def compare(a: _PathLike, b: _PathLike) -> List[Dict[str, Any]]:
    """Per recording (by name) in two batches: the final drift and segment error in each, and
    the change from `a` to `b`."""
    ra = {r["name"]: r for r in read_summary(a)}
    rb = {r["name"]: r for r in read_summary(b)}
    def f(v: Optional[str]) -> float:
        return float(v) if v not in ("", None) else math.nan

    out = []
    for name in [n for n in ra if n in rb] + [n for n in rb if n not in ra]:
        x, y = ra.get(name, {}), rb.get(name, {})
        da, db = f(x.get("final_drift_pct")), f(y.get("final_drift_pct"))
        sa, sb = f(x.get("seg_t_pct")), f(y.get("seg_t_pct"))
        out.append({"name": name, "status_a": x.get("status", "-"), "status_b": y.get("status", "-"),
                    "drift_a": da, "drift_b": db, "drift_change": db - da, "seg_t_a": sa, "seg_t_b": sb,
                    "seg_t_change": sb - sa})
    return out


# --- command line ----------------------------------------------------------------------------


def main(argv: Optional[List[str]] = None) -> int:
    """`stereovo batch SOURCE... --out DIR [...]`; exits 1 when any recording failed."""
    ap = argparse.ArgumentParser(prog="stereovo batch", description="Run many recordings (anything `stereovo run SOURCE` reads) into one folder with a summary, on a local pool of processes or on Ray.")
    ap.add_argument("sources", nargs="*", help="recordings: folders, bags or globs")
    ap.add_argument("--out", required=True, help="output folder: DIR/<name>/ per recording, summary.csv, report.html")
    ap.add_argument("--manifest", help="a TOML ([[run]] source, name, calib, gt, [run.params]) or CSV manifest")
    ap.add_argument("--params", help="parameter file for every recording (`stereovo params` prints one)")
    ap.add_argument("--workers", type=int, help="processes (local) or Ray CPUs (--ray local); default: cores / threads-per-run")
    ap.add_argument("--ray", nargs="?", const="local", help="run on Ray: `local` (default) starts one here, an address (host:port) joins a cluster")
    ap.add_argument("--threads-per-run", type=int, default=1, help="threads (and Ray CPUs) per recording [default: 1]")
    ap.add_argument("--retries", type=int, default=2, help="Ray: retries of a task whose worker died [default: 2]")
    ap.add_argument("--force", action="store_true", help="run recordings again even when their results match, and "
                    "accept a non-empty --out that is not a batch folder; never removes or overwrites what a batch did not write")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    try:
        rows = run(a.sources, a.out, manifest=a.manifest, params=a.params, workers=a.workers, ray=a.ray,
                   threads_per_run=a.threads_per_run, force=a.force, retries=a.retries)
    except BatchInterrupted as e:
        left = [r["name"] for r in e.rows if r["status"] == "interrupted"]
        print(f"stereovo batch: interrupted: {len(left)} recordings not done ({', '.join(left[:5])}"
              f"{', ...' if len(left) > 5 else ''}); {Path(a.out) / 'summary.csv'} written; the same command "
              f"runs them (the finished ones are skipped)", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("stereovo batch: interrupted before any recording ran", file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:
        print(f"stereovo batch: {e}", file=sys.stderr)
        return 2
    failed = [r for r in rows if r["status"] == "failed"]
    print(f"wrote {Path(a.out) / 'summary.csv'} and report.html: {len(rows)} recordings, {len(failed)} failed")
    return 1 if failed else 0


def compare_main(argv: Optional[List[str]] = None) -> int:
    """`stereovo batch-compare A B`: per recording, final drift and segment error in A and B."""
    ap = argparse.ArgumentParser(prog="stereovo batch-compare", description="Compare two batch folders (or summary.csv files) recording by recording.")
    ap.add_argument("a")
    ap.add_argument("b")
    a = ap.parse_args(argv)
    rows = compare(a.a, a.b)
    print(f"{'name':24} {'drift A %':>10} {'drift B %':>10} {'change':>9} {'seg A %':>9} {'seg B %':>9} {'change':>9}")
    for r in rows:
        print(f"{r['name']:24} {r['drift_a']:10.4f} {r['drift_b']:10.4f} {r['drift_change']:+9.4f} "
              f"{r['seg_t_a']:9.4f} {r['seg_t_b']:9.4f} {r['seg_t_change']:+9.4f}")
    ch = [r["drift_change"] for r in rows if not math.isnan(r["drift_change"])]
    if ch:
        print(f"median drift change {float(np.median(ch)):+.4f} points over {len(ch)} recordings")
    return 0


if __name__ == "__main__":
    sys.exit(main())
