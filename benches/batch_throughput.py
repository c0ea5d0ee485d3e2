"""Throughput of `stereovo batch`: recordings per minute with 1 and 2 workers, on the local pool
and on a local Ray instance, on rendered KITTI-like recordings (the car rig, `--frames` frames
each), and Ray's overhead per task (an empty task's round trip, and the batch's extra time per
recording over the local pool's at the same worker count).

    python benches/batch_throughput.py [--recordings 6] [--frames 50] [--no-ray]

With Ray it re-runs itself inside a network namespace of its own (loopback only) when
`unshare` works, so that nothing it sends leaves the machine.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--recordings", type=int, default=6)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--in-netns", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if not a.no_ray and not a.in_netns and shutil.which("unshare"):
        inner = f"ip link set lo up && exec {sys.executable} {Path(__file__).resolve()} --in-netns " + " ".join(
            f"--{k} {v}" for k, v in (("recordings", a.recordings), ("frames", a.frames)))
        r = subprocess.run(["unshare", "-n", "sh", "-c", inner], env=dict(os.environ, RAY_USAGE_STATS_ENABLED="0"))
        return r.returncode

    import stereovo_rs as sv
    from stereovo_rs import batch

    root = Path(tempfile.mkdtemp(prefix="stereovo-batch-bench-"))
    t = time.monotonic()
    seq = sv.synth.car(a.frames)
    first = sv.synth.write_kitti_sequence(seq, root / "src" / "car-00")
    for i in range(1, a.recordings):
        shutil.copytree(first, root / "src" / f"car-{i:02d}")
    print(f"rendered {a.recordings} recordings of {a.frames} frames in {time.monotonic() - t:.1f} s")
    srcs = sorted(str(p) for p in (root / "src").iterdir())

    def timed(**kw):
        out = root / f"out-{time.monotonic_ns()}"
        t0 = time.monotonic()
        rows = batch.run(srcs, out, progress=open(os.devnull, "w"), **kw)
        dt = time.monotonic() - t0
        assert all(r["status"] == "ok" for r in rows), rows
        return dt

    res = {}
    for w in (1, 2):
        res[("local", w)] = timed(workers=w)
    if not a.no_ray:
        import ray

        for w in (1, 2):
            ray.init(num_cpus=w, include_dashboard=False, log_to_driver=False)
            try:
                @ray.remote(num_cpus=1)
                def noop() -> int:
                    return 0

                ray.get(noop.remote())  # a worker started
                n = 50
                t0 = time.monotonic()
                for _ in range(n):
                    ray.get(noop.remote())
                res[("ray_noop_ms", w)] = 1e3 * (time.monotonic() - t0) / n
                res[("ray", w)] = timed(workers=w, ray="local")
            finally:
                ray.shutdown()
    print(f"{'engine':8} {'workers':>7} {'seconds':>8} {'recordings/min':>15}")
    for (eng, w), dt in res.items():
        if eng in ("local", "ray"):
            print(f"{eng:8} {w:7d} {dt:8.2f} {60 * a.recordings / dt:15.1f}")
    for eng in ("local", "ray"):
        if (eng, 1) in res:
            print(f"{eng}: 2 workers give {res[(eng, 1)] / res[(eng, 2)]:.2f}x the throughput of 1")
    for w in (1, 2):
        if ("ray", w) in res:
            extra = (res[("ray", w)] - res[("local", w)]) / a.recordings * w
            print(f"ray, {w} worker(s): empty task round trip {res[('ray_noop_ms', w)]:.2f} ms; "
                  f"extra time per task over the local pool {extra:+.2f} s")
    shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
