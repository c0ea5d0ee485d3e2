"""Latency of the ROS 2 node on the KITTI frames played at 10 Hz: from the image's arrival to
its `odom` message, and the node's overhead over `StereoOdometry.process` alone, at one and two
threads. Each run is a scenario of tests/python/ros2_scenario.py in a network namespace of its
own (loopback only). Needs the [ros2] extra, root (unshare -n) and the KITTI subset.

    python benches/ros2_latency.py [--frames 51] [--rate 10]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tests" / "python" / "ros2_scenario.py"
KITTI = Path(os.environ.get("STEREOVO_KITTI_DIR", ROOT / ".." / "shared" / "data" / "kitti_odometry" / "KITTI_sequence_1"))


def run(threads, frames, rate, domain):
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "cfg.json"
        out = Path(d) / "out.json"
        cfg.write_text(json.dumps({
            "frames": "kitti", "kitti_dir": str(KITTI), "n": frames, "mode": "rate", "rate_hz": rate,
            "node_args": ["-p", f"threads:={threads}"],
        }))
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
        inner = f"ip link set lo up && exec {sys.executable} {SCENARIO} {cfg} {out}"
        subprocess.run(["unshare", "-n", "sh", "-c", inner], env=env, check=True)
        return json.loads(out.read_text())


def pct(v, q):
    return float(np.percentile(np.asarray(v), q)) if len(v) else float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=51)
    ap.add_argument("--rate", type=float, default=10.0)
    a = ap.parse_args()
    print(f"KITTI frames at {a.rate:g} Hz ({a.frames} pairs), ms: median / 99th percentile")
    for k, threads in enumerate((1, 2)):
        rep = run(threads, a.frames, a.rate, 60 + k)
        st = [s for s in rep["statuses"] if "process_ms" in s][1:]  # the first frame has no motion
        proc = [s["process_ms"] for s in st]
        node = [s["latency_ms"] for s in st]
        over = [n - p for n, p in zip(node, proc)]
        dec = [s["decode_ms"] for s in st]
        wait = [s["wait_ms"] for s in st]
        e2e = rep["latency_ms"][1:]
        last = rep["statuses"][-1]
        first = [s for s in rep["statuses"] if "process_ms" in s][0]
        print(
            f"threads {threads}: image sent -> odom received {pct(e2e, 50):.2f} / {pct(e2e, 99):.2f} | "
            f"arrival -> published {pct(node, 50):.2f} / {pct(node, 99):.2f} | process {pct(proc, 50):.2f} / "
            f"{pct(proc, 99):.2f} | node overhead {pct(over, 50):.2f} / {pct(over, 99):.2f} | "
            f"(decode {pct(dec, 50):.2f}, wait {pct(wait, 50):.2f}) | "
            f"processed {last['processed']}, dropped {last['dropped']}"
        )
        # The first pair also checks the calibration; the second may queue behind it, and with
        # 50 pairs it is the 99th percentile.
        print(f"  first pair processed in {first['process_ms']:.1f} ms; the second waited {st[0]['wait_ms']:.2f} ms for it")


if __name__ == "__main__":
    main()
