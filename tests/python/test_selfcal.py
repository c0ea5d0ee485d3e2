"""The self-calibration from Python: a car rig told 1 px off in the right principal point is
estimated, corrected and warned about; the estimate is a frozen class with named fields; the
refined rig and the parameters round-trip. Bounds from tests/selfcal.rs's measurements (the car
over 40 frames: +1.00 ± 0.03 px); here 30 frames, with headroom."""

from __future__ import annotations

import numpy as np
import pytest

import stereovo_rs as sv


@pytest.fixture(scope="module")
def car():
    return sv.synth.car(30)


def told_cx(rig: sv.StereoRig, dx: float) -> sv.StereoRig:
    k = np.array([[rig.right.fx, 0, rig.right.cx + dx], [0, rig.right.fy, rig.right.cy], [0, 0, 1]])
    right = sv.Camera(k, rig.right.width, rig.right.height)
    return sv.StereoRig(rig.left, right, rig.T_right_left)


def drive(seq, rig, params=None):
    vo = sv.StereoOdometry(rig, params)
    for l, r in zip(seq.left, seq.right):
        vo.process(l, r)
    return vo


def test_a_principal_point_told_wrong_is_estimated_corrected_and_said(car, tmp_path):
    vo = drive(car, told_cx(car.rig, 1.0))
    e = vo.calibration_estimate
    assert isinstance(e, sv.CalibrationEstimate)
    assert abs(e.disparity_offset_px - 1.0) < 0.2, e
    assert e.disparity_offset_sigma_px < 0.15
    assert e.convergence_deg == pytest.approx(np.degrees(e.disparity_offset_px / car.rig.left.fx), rel=0.05)
    assert e.corrections >= 1 and e.applied_at is not None and e.observed
    assert "CalibrationEstimate(disparity_offset_px=" in repr(e)
    assert "disparity offset" in e.summary()
    assert any("self-calibration" in w for w in vo.warnings)
    with pytest.raises(AttributeError):
        e.applied_px = 0.0  # frozen
    refined = vo.refined_rig()
    assert abs(refined.right.cx - car.rig.right.cx) < 0.2
    # The refined rig is a rig file like any other.
    f = tmp_path / "refined.toml"
    f.write_text(refined.to_toml())
    assert sv.StereoRig.from_file(str(f)).right.cx == pytest.approx(refined.right.cx)


def test_off_means_none_and_the_section_round_trips(car):
    p = sv.Params()
    assert p.selfcal.enabled is True
    p.selfcal.enabled = False
    q = sv.Params.from_toml(p.to_toml())
    assert q.selfcal.enabled is False and q == p
    vo = drive(car, car.rig, p)
    assert vo.calibration_estimate is None
    bad = sv.Params()
    s = bad.selfcal
    s.min_pairs = 1
    bad.selfcal = s
    with pytest.raises(Exception, match="selfcal.min_pairs"):
        bad.validate()
