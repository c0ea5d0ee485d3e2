import os
from pathlib import Path

import pytest

KITTI_ENV = "STEREOVO_KITTI_DIR"
DEFAULT_KITTI = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "kitti_odometry" / "KITTI_sequence_1"


def kitti_dir() -> Path:
    """The KITTI subset: $STEREOVO_KITTI_DIR or ../shared/data/...; skip when absent, fail under CI."""
    d = Path(os.environ.get(KITTI_ENV, DEFAULT_KITTI))
    if not (d / "calib.txt").exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"KITTI data missing at {d} (required under CI=true)")
        pytest.skip(f"KITTI data not found at {d}")
    return d
