//! Stage kernels for side-by-side benchmarks (`benches/compare_opencv.py`); not a stable API.
//! Each runs its kernel `repeats` times with reused buffers, as the pipeline does.

use super::*;

/// A rectified (left, right) pair as two uint8 arrays.
type ImagePair<'py> = (Bound<'py, PyArray2<u8>>, Bound<'py, PyArray2<u8>>);

/// Harris response + NMS + bucketing with one reused detector: (N, 3) array of
/// (x, y, response) of the last run; sub-pixel refinement off.
#[pyfunction]
#[pyo3(signature = (img, max_corners=1500, bucket_size=50, repeats=1))]
pub fn harris<'py>(
    py: Python<'py>,
    img: &Bound<'py, PyAny>,
    max_corners: usize,
    bucket_size: usize,
    repeats: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let im = image_arg(img, "img")?;
    let v = im.view()?;
    let p = crate::features::harris::HarrisParams {
        max_corners,
        bucket_size: Some(bucket_size),
        subpixel: false,
        ..Default::default()
    };
    let corners = py
        .detach(|| -> crate::Result<Vec<crate::features::harris::Corner>> {
            let mut det = crate::features::harris::HarrisDetector::new(p)?;
            let mut out = Vec::new();
            for _ in 0..repeats.max(1) {
                det.detect_into(&v, &mut out);
            }
            Ok(out)
        })
        .py()?;
    let a = Array2::from_shape_fn((corners.len(), 3), |(i, j)| match j {
        0 => corners[i].ix as f64,
        1 => corners[i].iy as f64,
        _ => corners[i].response as f64,
    });
    Ok(a.into_pyarray(py))
}

/// Row-search NCC stereo matching of integer points (N, 2): disparities (NaN = no match).
/// The matcher's set-up (its copy of the pair) is part of every repetition.
#[pyfunction]
#[pyo3(signature = (left, right, points, max_disparity=256, radius=5, lr_check=true, repeats=1))]
#[allow(clippy::too_many_arguments)]
pub fn stereo_match<'py>(
    py: Python<'py>,
    left: &Bound<'py, PyAny>,
    right: &Bound<'py, PyAny>,
    points: Vec<(usize, usize)>,
    max_disparity: usize,
    radius: usize,
    lr_check: bool,
    repeats: usize,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (l, r) = (image_arg(left, "left")?, image_arg(right, "right")?);
    let mut p = crate::features::ncc::StereoParams {
        max_disparity: Some(max_disparity),
        radius,
        ..Default::default()
    };
    if !lr_check {
        p.lr_tolerance = -1.0;
    }
    let (lv, rv) = (l.view()?, r.view()?);
    let out = py
        .detach(|| -> crate::Result<Vec<f64>> {
            let mut m = crate::features::ncc::StereoMatcher::new(p)?;
            let mut out = Vec::new();
            for _ in 0..repeats.max(1) {
                m.set_images(&lv, &rv);
                out = points
                    .iter()
                    .map(|&(x, y)| m.match_point(x, y).map_or(f64::NAN, |d| d.disparity as f64))
                    .collect();
            }
            Ok(out)
        })
        .py()?;
    Ok(out.into_pyarray(py))
}

/// A rig's rectification: [map_x_left, map_y_left, map_x_right, map_y_right] float32 maps
/// (source coordinates per rectified pixel, -1 outside), or None for a rectified rig.
#[pyfunction]
pub fn rectify_maps<'py>(
    py: Python<'py>,
    rig: PyRef<'py, PyStereoRig>,
) -> PyResult<Option<Vec<Bound<'py, PyArray2<f32>>>>> {
    let r = crate::rectify::Rectifier::new(&rig.inner).py()?;
    let Some((ml, mr)) = r.maps().py()? else {
        return Ok(None);
    };
    let mut out = Vec::new();
    for m in [ml, mr] {
        let (x, y) = m.to_float_maps();
        for v in [x, y] {
            let a = Array2::from_shape_vec((m.height(), m.width()), v)
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
            out.push(a.into_pyarray(py));
        }
    }
    Ok(Some(out))
}

/// Builds the rig's maps once, then rectifies the raw pair `repeats` times; returns the
/// last pair.
#[pyfunction]
#[pyo3(signature = (rig, left, right, repeats=1))]
pub fn rectify<'py>(
    py: Python<'py>,
    rig: PyRef<'py, PyStereoRig>,
    left: &Bound<'py, PyAny>,
    right: &Bound<'py, PyAny>,
    repeats: usize,
) -> PyResult<ImagePair<'py>> {
    let (l, r) = (image_arg(left, "left")?, image_arg(right, "right")?);
    let rect = crate::rectify::Rectifier::new(&rig.inner).py()?;
    let (lv, rv) = (l.view()?, r.view()?);
    let (a, b) = py
        .detach(|| -> crate::Result<(GrayImage, GrayImage)> {
            let (mut a, mut b) = (GrayImage::default(), GrayImage::default());
            for _ in 0..repeats.max(1) {
                rect.rectify_into(&lv, &rv, &mut a, &mut b)?;
            }
            Ok((a, b))
        })
        .py()?;
    Ok((gray_into_np(py, a)?, gray_into_np(py, b)?))
}
