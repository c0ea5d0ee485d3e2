//! The synthetic renderer's sequences for tests and demos (`stereovo_rs.synth`).

use super::*;

/// A rendered synthetic sequence with ground truth.
#[pyclass(name = "SyntheticSequence", module = "stereovo_rs.synth", frozen)]
pub(super) struct PySequence {
    pub(super) inner: crate::synth::SyntheticSequence,
}

#[pymethods]
impl PySequence {
    #[getter]
    fn rig(&self) -> PyStereoRig {
        PyStereoRig {
            inner: self.inner.rig,
        }
    }
    /// Left images, a list of (H, W) uint8 arrays.
    #[getter]
    fn left<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray2<u8>>>> {
        self.inner
            .left
            .iter()
            .map(|i| gray_into_np(py, i.clone()))
            .collect()
    }
    #[getter]
    fn right<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray2<u8>>>> {
        self.inner
            .right
            .iter()
            .map(|i| gray_into_np(py, i.clone()))
            .collect()
    }
    /// (N, 4, 4) ground-truth poses of left camera i in left camera 0.
    #[getter]
    fn poses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        np_poses(py, &self.inner.poses)
    }
    fn __len__(&self) -> usize {
        self.inner.left.len()
    }
    fn __repr__(&self) -> String {
        format!(
            "SyntheticSequence(frames={}, size={}x{})",
            self.inner.left.len(),
            self.inner.rig.left.width,
            self.inner.rig.left.height
        )
    }
}

/// The paper's toed-in rig (units cm).
#[pyfunction]
pub(super) fn paper_rig() -> PyStereoRig {
    PyStereoRig {
        inner: crate::synth::paper_rig(),
    }
}

/// The paper's four motions: list of (name, 4x4 rover motion).
#[pyfunction]
pub(super) fn paper_cases<'py>(py: Python<'py>) -> Vec<(&'static str, Bound<'py, PyArray2<f64>>)> {
    crate::synth::paper_cases()
        .into_iter()
        .map(|(n, m)| (n, np_mat(py, &m.to_homogeneous())))
        .collect()
}

/// Renders the paper's scene through the paper's rig (or `rig`, its left camera on the paper's
/// left mount, lens distortion included) with the rover at each of `rover_poses` ((N, 4, 4),
/// pose of the rover in the scene frame; identity is the reference).
#[pyfunction]
#[pyo3(signature = (rover_poses, supersample=2, noise_sigma=0.0, seed=1, rig=None))]
pub(super) fn render_paper_scene(
    py: Python<'_>,
    rover_poses: &Bound<'_, PyAny>,
    supersample: usize,
    noise_sigma: f64,
    seed: u64,
    rig: Option<PyRef<'_, PyStereoRig>>,
) -> PyResult<PySequence> {
    let poses: Vec<_> = poses_arg(rover_poses, "rover_poses")?
        .into_iter()
        .map(|p| p.0)
        .collect();
    if supersample == 0 || supersample > 8 {
        return Err(PyValueError::new_err("supersample must be in 1..=8"));
    }
    let rp = crate::synth::RenderParams {
        supersample,
        noise_sigma,
        noise_seed: seed,
    };
    let rig = rig.map_or_else(crate::synth::paper_rig, |r| r.inner);
    let seq = super::interruptible(py, |stop| {
        let (t_rl, _) = crate::synth::paper_mounts();
        crate::synth::render_sequence_until(
            &crate::synth::paper_scene(),
            &rig,
            &t_rl,
            &poses,
            &rp,
            stop,
        )
    })?;
    Ok(PySequence { inner: seq })
}

/// The most frames a rendered sequence holds.
const MAX_RENDERED_FRAMES: usize = 5000;

/// A renderer of `frames` pairs that asks its closure before each frame whether to stop.
type Render = fn(usize, &dyn Fn() -> bool) -> crate::synth::SyntheticSequence;

/// A rendered sequence of `frames` (2 to [`MAX_RENDERED_FRAMES`]) pairs from `render`, off the
/// GIL; Ctrl-C stops it between frames (KeyboardInterrupt).
fn rendered(py: Python<'_>, frames: usize, render: Render) -> PyResult<PySequence> {
    // The frames are held in memory (about 1-3 MB a pair): a bound keeps a typo from
    // filling it.
    if !(2..=MAX_RENDERED_FRAMES).contains(&frames) {
        return Err(PyValueError::new_err(format!(
            "frames must be in 2..={MAX_RENDERED_FRAMES}, got {frames}"
        )));
    }
    Ok(PySequence {
        inner: super::interruptible(py, |stop| render(frames, stop))?,
    })
}

/// The paper's toed-in rig driving over gravel towards boxes (the criterion bench's paper-rig
/// sequence, `scenarios::paper_rover`).
#[pyfunction]
#[pyo3(signature = (frames=12))]
pub(super) fn paper_rover(py: Python<'_>, frames: usize) -> PyResult<PySequence> {
    rendered(py, frames, crate::synth::scenarios::paper_rover_until)
}

/// A KITTI-like rectified rig (1241x376, f = 718.9 px, 0.54 m baseline; units m) driving 1 m
/// a frame down a street between brick walls and parked cars, turning 0.5° a frame
/// (`scenarios::car`).
#[pyfunction]
#[pyo3(signature = (frames=20))]
pub(super) fn car(py: Python<'_>, frames: usize) -> PyResult<PySequence> {
    rendered(py, frames, crate::synth::scenarios::car_until)
}

/// The embedded demo sequence (`stereovo demo`).
#[pyfunction]
#[pyo3(signature = (frames=16))]
pub(super) fn demo_sequence(py: Python<'_>, frames: usize) -> PyResult<PySequence> {
    rendered(py, frames, crate::synth::demo_sequence_until)
}
