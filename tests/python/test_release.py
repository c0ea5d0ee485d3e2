"""The release's checks that can run here: one version everywhere, and the release workflow
well formed (it cannot run here: it needs GitHub's runners)."""

import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest

import stereovo_rs

ROOT = Path(__file__).resolve().parents[2]


def test_one_version_from_cargo_toml():
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text())["package"]["version"]
    py = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in py and "version" in py["dynamic"]
    out = subprocess.run([str(Path(sys.executable).parent / "stereovo"), "--version"], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["stereovo", cargo]
    assert stereovo_rs.__version__ == cargo == version("stereovo-rs")


def test_the_release_workflow_builds_every_platform_and_publishes_by_trusted_publishing():
    yaml = pytest.importorskip("yaml")
    wf = yaml.safe_load((ROOT / ".github" / "workflows" / "release.yml").read_text())
    on = wf.get("on", wf.get(True))  # YAML 1.1 reads a bare `on` as true
    assert on["push"]["tags"] == ["v*"]
    jobs = wf["jobs"]
    uses = {s.get("uses", "").split("@")[0] for j in jobs.values() for s in j["steps"]}
    assert {"actions/checkout", "PyO3/maturin-action", "actions/upload-artifact", "actions/download-artifact",
            "pypa/gh-action-pypi-publish"} <= uses
    targets = {(m["os"].split("-")[0], m["target"]) for m in jobs["wheels"]["strategy"]["matrix"]["include"]}
    assert targets == {("ubuntu", "x86_64"), ("ubuntu", "aarch64"), ("macos", "x86_64"), ("macos", "aarch64"), ("windows", "x64")}
    assert all(m.get("manylinux") == "2014" for m in jobs["wheels"]["strategy"]["matrix"]["include"] if m["os"].startswith("ubuntu"))
    sdist = [s for s in jobs["sdist"]["steps"] if s.get("uses", "").startswith("PyO3/maturin-action")]
    assert sdist and sdist[0]["with"]["command"] == "sdist"
    pub = jobs["publish-pypi"]
    assert pub["permissions"]["id-token"] == "write" and set(pub["needs"]) == {"wheels", "sdist"}
    # Trusted publishing: no token in the PyPI step.
    assert not any("password" in s.get("with", {}) for s in pub["steps"])
