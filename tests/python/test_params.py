"""Params from Python: every Rust field is reachable, reaches the pipeline, and round-trips
through TOML; the presets in configs/ are the Rust presets; file errors name line and field."""

from pathlib import Path

import numpy as np
import pytest

import stereovo_rs as svo

ROOT = Path(__file__).resolve().parents[2]


def get(p, dotted):
    obj = p
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def put(p, dotted, value):
    *path, last = dotted.split(".")
    obj = p
    for part in path:
        obj = getattr(obj, part)
    setattr(obj, last, value)


def changed(v):
    """A valid value different from the default v, of the same type."""
    if v is None:
        return 7  # an unset pixel range, now set
    if isinstance(v, bool):
        return not v
    if isinstance(v, int):
        return v + 1
    # (Its fixed point, 0.13, is no default.)
    return v * 0.9 + 0.013 if v > 0 else 0.5


def small_rig():
    K = np.array([[400.0, 0, 159.5], [0, 400.0, 119.5], [0, 0, 1]])
    return svo.StereoRig.rectified(K, 0.1, 320, 240)


def test_every_field_is_reachable_reaches_rust_and_round_trips():
    names = svo.Params.field_names()
    # The ten sections and threads; a Rust field missing in Python would fail get() here.
    assert len(names) > 50 and "threads" in names and "check.history" in names
    rig = small_rig()
    for name in names:
        p = svo.Params()
        v = changed(get(p, name))
        put(p, name, v)
        assert get(p, name) == pytest.approx(v, rel=1e-6), name  # f32 fields round to f32
        p.validate()
        back = svo.Params.from_toml(p.to_toml())
        assert back == p, name
        assert back != svo.Params(), name
        # The pipeline sees the value (ranges set explicitly stay as given).
        vo = svo.StereoOdometry(rig, p)
        assert get(vo.params, name) == pytest.approx(v, rel=1e-6), name


def test_toml_text_and_presets():
    text = svo.Params().to_toml()
    assert "# max_disparity = (unset: derived from the rig)" in text
    assert svo.Params.from_toml(text) == svo.Params()
    assert svo.Params.from_toml("") == svo.Params()
    assert svo.Params.from_file(ROOT / "configs" / "paper_rig.toml") == svo.Params.paper_rig()
    assert svo.Params.from_file(str(ROOT / "configs" / "paper_quest.toml")) == svo.Params.paper_quest()


def test_file_errors_name_line_and_field(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("threads = 1\n[stereo]\nmax_disparty = 3\n")
    with pytest.raises(svo.ParseError, match=r"p\.toml:3: cannot parse `stereo\.max_disparty`.*unknown field"):
        svo.Params.from_file(f)
    with pytest.raises(svo.ParseError, match=r"`motion\.refine`"):
        svo.Params.from_toml("[motion]\nrefine = 'yes'\n")
    with pytest.raises(ValueError, match="check.history"):
        svo.Params.from_toml("[check]\nhistory = 1\n")
    with pytest.raises(OSError):
        svo.Params.from_file(tmp_path / "missing.toml")
