//! numpy <-> Rust: images through rust-numpy's read-only views (2-D uint8, or HxWx3/4
//! converted to grey), 3x3/4x4 matrices, vector sets and pose stacks, each error naming the
//! argument and the shape it needs.

use super::*;

/// An image argument: a C-contiguous 2-D uint8 array is read in place, through rust-numpy's
/// read-only borrow (no Rust code can write to it while it is held); any other layout, or
/// colour, is converted into an owned grey image first.
pub(super) enum ImageArg<'py> {
    Borrowed {
        array: PyReadonlyArrayDyn<'py, u8>,
        width: usize,
        height: usize,
    },
    Owned(GrayImage),
}

impl ImageArg<'_> {
    /// The image's pixels; the view is `Send`, so the work on it can run with the GIL released.
    pub(super) fn view(&self) -> PyResult<ImageView<'_>> {
        match self {
            ImageArg::Borrowed {
                array,
                width,
                height,
            } => {
                // Checked contiguous in `image_arg`; an error, not a panic, all the same.
                let data = array
                    .as_slice()
                    .map_err(|e| PyValueError::new_err(e.to_string()))?;
                ImageView::new(data, *width, *height).py()
            }
            ImageArg::Owned(img) => img.view().py(),
        }
    }
}

/// Reads a 2-D uint8 (or HxWx3/4 uint8, converted to grey) numpy array: in place when it is a
/// C-contiguous 2-D array (the usual `cv2.imread` result), else into an owned image.
pub(super) fn image_arg<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<ImageArg<'py>> {
    let arr = obj.cast::<PyArrayDyn<u8>>().map_err(|_| {
        let is_array = obj.cast::<numpy::PyUntypedArray>().is_ok();
        let ty = obj
            .getattr("dtype")
            .map(|d| {
                if is_array {
                    format!("a numpy array of dtype {d}")
                } else {
                    format!("a numpy scalar of dtype {d}, not an image (a HxW array)")
                }
            })
            .unwrap_or_else(|_| {
                obj.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            });
        PyTypeError::new_err(format!("{name} must be a uint8 numpy array, got {ty}"))
    })?;
    let ro: PyReadonlyArrayDyn<'py, u8> = arr.readonly();
    let shape = ro.shape().to_vec();
    let shape_err = || {
        PyValueError::new_err(format!(
            "{name} must be HxW or HxWx3 uint8, got shape {shape:?}"
        ))
    };
    match shape.as_slice() {
        [h, w] if *h > 0 && *w > 0 => {
            let (width, height) = (*w, *h);
            // `as_slice` also takes Fortran order, which would read the image transposed.
            if ro.is_c_contiguous() {
                return Ok(ImageArg::Borrowed {
                    array: ro,
                    width,
                    height,
                });
            }
            // Any other layout (a crop, a strided view, Fortran order): copied in logical order.
            let data: Vec<u8> = ro.as_array().iter().copied().collect();
            Ok(ImageArg::Owned(
                GrayImage::from_vec(data, width, height).py()?,
            ))
        }
        [h, w, c] if *h > 0 && *w > 0 && (*c == 3 || *c == 4) => {
            let gray = match ro.as_slice() {
                Ok(s) if ro.is_c_contiguous() => rgb_to_gray(s, *w, *h, *c),
                _ => {
                    let data: Vec<u8> = ro.as_array().iter().copied().collect();
                    rgb_to_gray(&data, *w, *h, *c)
                }
            };
            Ok(ImageArg::Owned(gray.py()?))
        }
        _ => Err(shape_err()),
    }
}

pub(super) fn mat3_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Matrix3<f64>> {
    let v: Vec<Vec<f64>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a 3x3 array of numbers")))?;
    if v.len() != 3 || v.iter().any(|r| r.len() != 3) {
        return Err(PyValueError::new_err(format!("{name} must be 3x3")));
    }
    Ok(Matrix3::from_fn(|i, j| v[i][j]))
}

pub(super) fn mat4_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Matrix4<f64>> {
    let v: Vec<Vec<f64>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a 4x4 array of numbers")))?;
    if v.len() != 4 || v.iter().any(|r| r.len() != 4) {
        return Err(PyValueError::new_err(format!("{name} must be 4x4")));
    }
    Ok(Matrix4::from_fn(|i, j| v[i][j]))
}

pub(super) fn vectors_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vector3<f64>>> {
    let v: Vec<Vec<f64>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be an (N, 3) array of numbers")))?;
    v.iter()
        .map(|r| {
            if r.len() == 3 {
                Ok(Vector3::new(r[0], r[1], r[2]))
            } else {
                Err(PyValueError::new_err(format!(
                    "{name} must have shape (N, 3)"
                )))
            }
        })
        .collect()
}

/// A `rows x cols` float64 array as a matrix, or an error naming `name`.
pub(super) fn fixed_mat<const R: usize, const C: usize>(
    a: &PyReadonlyArray2<'_, f64>,
    name: &str,
) -> PyResult<nalgebra::SMatrix<f64, R, C>> {
    let v = a.as_array();
    if v.shape() != [R, C] {
        return Err(PyValueError::new_err(format!(
            "{name} must be {R}x{C}, got shape {:?}",
            v.shape()
        )));
    }
    Ok(nalgebra::SMatrix::from_fn(|i, j| v[(i, j)]))
}

/// A 4x4 float64 array as a rigid transform, or an error naming `name`.
pub(super) fn pose_arg(
    a: &PyReadonlyArray2<'_, f64>,
    name: &str,
) -> PyResult<nalgebra::Isometry3<f64>> {
    crate::geometry::pose::iso_from_matrix4(&fixed_mat::<4, 4>(a, name)?, name).py()
}

/// A matrix as a 2-D float64 array.
pub(super) fn np_fixed<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &nalgebra::SMatrix<f64, R, C>,
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((R, C), |(i, j)| m[(i, j)]).into_pyarray(py)
}

pub(super) fn np_mat<'py>(py: Python<'py>, m: &Matrix4<f64>) -> Bound<'py, PyArray2<f64>> {
    np_fixed(py, m)
}

pub(super) fn np_poses<'py>(py: Python<'py>, poses: &[Pose]) -> Bound<'py, PyArray3<f64>> {
    Array3::from_shape_fn((poses.len(), 4, 4), |(k, i, j)| poses[k].matrix()[(i, j)])
        .into_pyarray(py)
}

pub(super) fn poses_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Pose>> {
    let v: Vec<Vec<Vec<f64>>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be an (N, 4, 4) array")))?;
    v.iter()
        .enumerate()
        .map(|(k, m)| {
            if m.len() != 4 || m.iter().any(|r| r.len() != 4) {
                return Err(PyValueError::new_err(format!("{name}[{k}] must be 4x4")));
            }
            let mm = Matrix4::from_fn(|i, j| m[i][j]);
            if mm.iter().any(|v| !v.is_finite()) {
                return Err(PyValueError::new_err(format!(
                    "{name}[{k}] has a non-finite entry (NaN or inf): a pose is a finite rigid 4x4 matrix"
                )));
            }
            // A pose, not a calibration: the message says which.
            crate::geometry::pose::iso_from_matrix4(&mm, &format!("{name}[{k}]"))
                .map(Pose)
                .map_err(|e| match e {
                    crate::Error::InvalidCalibration(why) => {
                        PyValueError::new_err(format!("not a rigid pose: {why}"))
                    }
                    e => PyValueError::new_err(e.to_string()),
                })
        })
        .collect()
}

/// `img` as a 2-D uint8 array that takes over its pixels (no copy).
pub(super) fn gray_into_np<'py>(
    py: Python<'py>,
    img: GrayImage,
) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let shape = (img.height(), img.width());
    let a = Array2::from_shape_vec(shape, img.into_vec())
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py))
}
