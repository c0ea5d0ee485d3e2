"""Run by test_batch.py inside a network namespace of its own (loopback only): a batch on a
local Ray instance of 2 CPUs, with the Ray worker running recording `kill` killed (SIGKILL)
while its task runs. Prints a JSON report as its last line."""

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from stereovo_rs import batch

cfg = json.loads(sys.argv[1])
out = Path(cfg["out"])
result = {}


def go() -> None:
    result["rows"] = batch.run(cfg["sources"], out, ray="local", workers=2)


t = threading.Thread(target=go)
t.start()
killed = None
deadline = time.monotonic() + 300
while t.is_alive() and killed is None and time.monotonic() < deadline:
    # A task's temporary folder is named after the process it runs in: the Ray worker.
    for d in out.glob(f".{cfg['kill']}.tmp-*"):
        pid = int(d.name.split(".tmp-")[1].split("-")[0])
        if pid != os.getpid():
            os.kill(pid, signal.SIGKILL)
            killed = pid
            break
    time.sleep(0.005)
t.join()
print(json.dumps({"killed": killed, "statuses": [r["status"] for r in result.get("rows", [])]}))
