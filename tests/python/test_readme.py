"""The README's Python quick start runs verbatim inside the KITTI folder (here a temporary
folder linking to its files, so that est.txt is not written into the shared data)."""

import contextlib
import io
import os
import re
from pathlib import Path

from conftest import kitti_dir

README = Path(__file__).resolve().parents[2] / "README.md"


def python_blocks():
    text = README.read_text()
    quick = text[text.index("## Quick start"):]
    quick = quick[: quick.index("\n## ", 1)]
    return re.findall(r"```python\n(.*?)```", quick, re.S)


def test_quick_start_runs_verbatim(tmp_path):
    d = kitti_dir()
    for name in ["calib.txt", "image_l", "image_r", "poses.txt"]:
        (tmp_path / name).symlink_to(d / name)
    blocks = python_blocks()
    assert len(blocks) == 2
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        scope: dict = {}
        with contextlib.redirect_stdout(out):
            for b in blocks:
                exec(compile(b, str(README), "exec"), scope)
    finally:
        os.chdir(cwd)
    printed = out.getvalue()
    assert "354" in printed  # the disparity range derived for KITTI
    assert "drift" in printed.lower()
    assert len((tmp_path / "est.txt").read_text().splitlines()) == 51
    assert scope["est"].ok and scope["est"].failure is None
