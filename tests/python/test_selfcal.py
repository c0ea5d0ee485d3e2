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
    # A principal point moves every column alike: no growth across the image, none applied,
    # and the offset read as the right cx (measured: +1.01 ± 0.03 px over the car's frames).
    assert abs(e.cx_error_px - 1.0) < 0.2, e
    assert e.applied_curvature_px == 0.0 and not e.convergence_confirmed, e
    assert abs(e.convergence_deg) < 3 * e.convergence_sigma_deg + 0.01, e
    assert e.convergence_from_rows_deg is not None
    assert e.corrections >= 1 and e.applied_at is not None and e.observed
    # The sliding window held every frame at the first correction and rescaled them with it.
    assert e.first_applied_at is not None and e.rescaled_from == 1, e.summary()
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


def test_a_right_camera_told_turned_is_corrected_from_the_rows(car):
    """The right camera told 0.3° of pitch (4 px of rows): the first pair's rows fit the turn,
    the rig is turned back (within its sigmas of the rectified pair it is) and the run drives
    as the true rig. Measured (tests/selfcal.rs, 40 frames): -0.3002° ± 0.0005°."""
    told = sv.StereoRig(car.rig.left, car.rig.right, rot_x(0.3) @ car.rig.T_right_left)
    vo = drive(car, told)
    h = vo.calibration_health
    assert isinstance(h.row_fit, sv.RowFit) and h.row_band_px >= 2
    assert h.row_fit.used >= 30 and "RowFit(rotation_deg=" in repr(h.row_fit)
    assert "corrected before the run" in h.warning
    rows = vo.calibration_estimate.rows
    assert isinstance(rows, sv.RowCorrection)
    assert abs(rows.pitch_deg + 0.3) < 0.01 and rows.pitch_sigma_deg < 0.005, rows
    assert rows.roll_deg == 0.0 and rows.cy_px == 0.0 and rows.rectified
    assert abs(rows.rows_after_px) < 0.1 and rows.rows_before_px > 3.0
    assert "RowCorrection(pitch_deg=" in repr(rows) and "pitch" in rows.summary()
    assert "rows:" in vo.calibration_estimate.summary()
    with pytest.raises(AttributeError):
        rows.pitch_deg = 0.0  # frozen
    assert vo.statuses[:5] == ["ok"] * 5, vo.statuses[:5]
    np.testing.assert_allclose(vo.refined_rig().T_right_left, car.rig.T_right_left, atol=1e-12)
    # The true rig: a fit, and no correction.
    exact = drive(car, car.rig)
    assert exact.calibration_estimate.rows is None
    assert exact.calibration_health.row_fit is not None


def rot_x(deg: float) -> np.ndarray:
    """A 4x4 turn about x: applied after T_right_left, the right camera turned about its own x."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    m = np.eye(4)
    m[1:3, 1:3] = [[c, -s], [s, c]]
    return m
