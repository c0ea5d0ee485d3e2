//! Visual odometry over a sequence: the frame loop. Each pair goes through the front end
//! (rectify, detect, stereo-match, track), the motion against the reference frame, and the
//! self-check; the motion is chained into the trajectory of the physical left camera, the
//! reference moves on unless the image barely moved, and the back end (the sliding window
//! over keyframes, `window`) refines the recent poses.

use nalgebra::{Isometry3, Vector2, Vector3};

use super::calibration::CalibrationHealth;
use super::check::SelfChecker;
use super::frame::FrameData;
use super::frontend::Frontend;
use super::result::{PoseEstimate, TrackingStatus};
use super::selfcal::{turn_right, CalibrationEstimate, RowCorrection, SelfCal};
use super::window::{Window, WindowInput};
use crate::base::error::Result;
use crate::base::image::{GrayImage, ImageView};
use crate::geometry::camera::StereoRig;
use crate::geometry::pose::{Motion, Pose};
use crate::geometry::RectifiedStereo;
use crate::params::Params;

/// Visual odometry over a sequence: keeps the previous frame's features and 3-D points and
/// chains each frame's motion into the trajectory of the left camera (`T_0_i`).
///
/// Every frame gets a pose: a frame that cannot be measured is extrapolated at constant
/// velocity with a status that says so, and the run goes on.
///
/// With the sliding window (`window.size > 0`, the default) the recent keyframes' poses and
/// their landmarks are refined by a bundle adjustment at every new keyframe: the poses of the
/// frames still in the window change as later frames arrive, and
/// [`StereoOdometry::final_frames`] says how many have settled. `process` still returns at
/// once the frame's step as the front end measured it.
///
/// ```
/// use stereovo::{io::eval::evaluate, synth::scenarios, Params, StereoOdometry};
///
/// let seq = scenarios::car(4);
/// let mut vo = StereoOdometry::new(&seq.rig, &Params::default())?;
/// for (left, right) in seq.left.iter().zip(&seq.right) {
///     if let Some(est) = vo.process(&left.view()?, &right.view()?)? {
///         assert!(est.ok(), "{}", est.reason);
///     }
/// }
/// assert_eq!(vo.trajectory().len(), 4);
/// // The pixel ranges the defaults derived for this rig.
/// assert!(vo.params().stereo.max_disparity.is_some());
/// let ev = evaluate(&seq.poses, vo.trajectory())?;
/// assert!(ev.final_drift_percent < 1.0, "{ev}");
/// # Ok::<(), stereovo::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct StereoOdometry {
    frontend: Frontend,
    reference: Option<FrameData>,
    spare: FrameData,
    /// Last good motion in the rectified frame (constant-velocity prediction).
    velocity: Option<Isometry3<f64>>,
    trajectory: Vec<Pose>,
    statuses: Vec<TrackingStatus>,
    /// Pose given to the next first frame (set by `resume_from`).
    origin: Option<Pose>,
    /// Trajectory index of the reference (key) frame.
    keyframe: usize,
    /// The self-check and the recent frames it compares with.
    check: SelfChecker,
    /// Measured on the first pair.
    health: Option<CalibrationHealth>,
    /// Frames skipped since the reference (`skip_frame`): the next measurement spans
    /// `skipped + 1` frame intervals.
    skipped: usize,
    /// The sliding window over keyframes (`window.size > 0`).
    window: Option<Box<Window>>,
    /// The last pair as given, to recognise a repeated one.
    last_pair: (GrayImage, GrayImage),
    /// The self-calibration of the disparity offset (`selfcal.enabled`).
    selfcal: Option<SelfCal>,
    /// The first frame whose step took the first correction's scale (see
    /// [`CalibrationEstimate::rescaled_from`]).
    rescaled_from: Option<usize>,
    /// The rig as given.
    rig: StereoRig,
    /// The rig with the rows' correction (the right camera turned), when one was made.
    rows_rig: Option<StereoRig>,
}

impl StereoOdometry {
    /// Odometry for `rig` with `params`; the pixel ranges left unset are derived from the rig.
    pub fn new(rig: &StereoRig, params: &Params) -> Result<Self> {
        let frontend = Frontend::new(rig, params)?;
        let wp = frontend.params().window;
        let sp = frontend.params().selfcal;
        Ok(Self {
            selfcal: sp.enabled.then(|| SelfCal::new(sp, frontend.geometry().fx)),
            rescaled_from: None,
            rig: *rig,
            rows_rig: None,
            window: (wp.size > 0).then(|| Box::new(Window::new(wp, &frontend))),
            check: SelfChecker::new(frontend.params().check, frontend.geometry().baseline),
            frontend,
            reference: None,
            spare: FrameData::default(),
            velocity: None,
            trajectory: Vec::new(),
            statuses: Vec::new(),
            origin: None,
            keyframe: 0,
            health: None,
            skipped: 0,
            last_pair: Default::default(),
        })
    }

    /// The rectified geometry the pipeline works in.
    pub fn geometry(&self) -> RectifiedStereo {
        self.frontend.geometry()
    }

    /// The parameters in use: the given ones with every pixel range derived from the rig
    /// (see [`Params::resolve`]).
    pub fn params(&self) -> &Params {
        self.frontend.params()
    }

    /// How well the calibration fits the images, measured on the first pair (`None` before
    /// it).
    pub fn calibration_health(&self) -> Option<&CalibrationHealth> {
        self.health.as_ref()
    }

    /// What the self-calibration knows of the disparity offset (see
    /// [`CalibrationEstimate`]); `None` with `selfcal.enabled = false`.
    pub fn calibration_estimate(&self) -> Option<CalibrationEstimate> {
        self.selfcal.as_ref().map(|s| CalibrationEstimate {
            rescaled_from: self.rescaled_from,
            ..s.estimate()
        })
    }

    /// The rig as given, with the self-calibration's corrections: the right camera turned by
    /// the rows' correction, if one was made; turned about its rectified vertical axis by the
    /// convergence the disparity offset's growth reads (κ / f), when applied; and the rest of
    /// the offset applied (δ - κ) moved into its principal point (cx less it, in the right
    /// camera's pixels). It is the rig a later run can be given with `selfcal.enabled =
    /// false`; without corrections, the rig as given.
    pub fn refined_rig(&self) -> StereoRig {
        let mut r = self.rows_rig.unwrap_or(self.rig);
        let g = self.frontend.geometry();
        let (delta, kappa) = (g.disparity_offset, g.disparity_curvature);
        if kappa != 0.0 {
            // The right columns move by f·ψ·(1 + x_r²) for a turn ψ about the rectified
            // vertical axis: turned back by -κ / f, which takes κ from δ as well.
            let turn = Vector3::new(0.0, -kappa / g.fx, 0.0);
            r = turn_right(&r, &self.frontend.r_rect_right(), &turn);
        }
        // Rectified px to the right camera's own px: the rectifying rotation is small, so
        // its focal lengths' ratio converts.
        r.right.cx -= (delta - kappa) * r.right.fx / g.fx;
        r
    }

    /// Processes the next stereo pair. Returns `None` for the first frame, else the motion from
    /// the previous frame. A frame that cannot be tracked yields an estimate with `ok() == false`;
    /// its pose is extrapolated at constant velocity, the odometry re-initialises on it and the
    /// run goes on. Errors are reserved for bad input (wrong image size, left and right
    /// swapped, ...).
    pub fn process(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
    ) -> Result<Option<PoseEstimate>> {
        // A pair repeated pixel for pixel says nothing new: zero motion, and the reference,
        // the velocity and the self-check's history stay as they were, so that the next
        // pair is predicted as if the repeat had not been there.
        if self.reference.is_some()
            && left.same_pixels(&self.last_pair.0)
            && right.same_pixels(&self.last_pair.1)
        {
            return self.repeat().map(Some);
        }
        let out = self.measure(left, right);
        // Only a pair that was measured can be repeated: bad input stays an error each time.
        match &out {
            Ok(_) => {
                left.copy_into(&mut self.last_pair.0);
                right.copy_into(&mut self.last_pair.1);
            }
            Err(_) => self.last_pair = Default::default(),
        }
        out
    }

    /// [`StereoOdometry::process`] of a pair that is not a repeat.
    fn measure(
        &mut self,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
    ) -> Result<Option<PoseEstimate>> {
        // Helpers parked since the last frame get up during the size checks and copies.
        self.frontend.wake();
        let mut cur = std::mem::take(&mut self.spare);
        let span = std::mem::take(&mut self.skipped) + 1;
        // Over skipped frames the constant-velocity prior spans several intervals.
        let prior = match self.velocity {
            Some(v) if span > 1 => Some(power(&v, span as f64)),
            v => v,
        };
        let Some(mut reference) = self.reference.take() else {
            // The first frame, or the first after a reset: it becomes the reference.
            self.frontend.process(left, right, &mut cur)?;
            if self.health.is_none() {
                let mut health = self.frontend.first_pair_check(left, right, &cur)?;
                let mut rows_fit = health.warning.is_none();
                if let Some((c, after)) = self.correct_rows(&health, left, right, &mut cur)? {
                    rows_fit = after;
                    let done = c.describe();
                    health.warning = Some(match health.warning {
                        Some(w) => format!("{w}; {done}"),
                        None => format!("calibration did not fit these images: {done}"),
                    });
                }
                // Disparities matched on rows that disagree are biased: the offset they
                // show is not the calibration's, so it is reported, never applied.
                if let (Some(s), false) = (&mut self.selfcal, rows_fit) {
                    s.block(
                        "the first pair's calibration check found the rows off, and \
                         disparities matched on wrong rows bias it; fix the rows (pitch, roll, \
                         cy) of the calibration first",
                    );
                }
                // The rows' x·y term reads the convergence independently of the disparities.
                if let (Some(s), Some(f)) = (&mut self.selfcal, &health.row_fit) {
                    s.set_rows_turn(-f.rotation[1], f.sigma[1]);
                }
                self.health = Some(health);
            }
            self.reference = Some(cur);
            // After a reset the trajectory continues from its last pose.
            let start = self
                .origin
                .take()
                .or(self.trajectory.last().copied())
                .unwrap_or_else(Pose::identity);
            self.trajectory.push(start);
            self.statuses.push(TrackingStatus::Ok);
            self.keyframe = self.trajectory.len() - 1;
            if let Some(w) = &mut self.window {
                w.push(
                    &mut self.frontend,
                    &mut self.trajectory,
                    WindowInput {
                        frame: self.keyframe,
                        ok: true,
                        mean_flow: 0.0,
                        tracked_fraction: 1.0,
                        covariance: None,
                        data: self.reference.as_ref(),
                    },
                )?;
            }
            return Ok(None);
        };
        // 1. The front end: the pair rectified, its corners matched in stereo, and the
        //    reference's features followed into it. Bad input keeps the reference.
        let front = match self
            .frontend
            .follow(&reference, left, right, &mut cur, prior.as_ref())
        {
            Ok(front) => front,
            Err(e) => {
                self.reference = Some(reference);
                return Err(e);
            }
        };
        // 2. The motion against the keyframe.
        let (mut rect_motion, mut est) =
            self.frontend
                .estimate_from(&reference, &cur, prior.as_ref(), front.tracked)?;
        // 3. The self-check: a doubtful measurement is measured again with the full search.
        if self.check.enabled() {
            (rect_motion, est) = self.check.run(
                &mut self.frontend,
                &reference,
                &mut cur,
                prior,
                rect_motion,
                est,
                front.narrowed,
            )?;
        }
        // 4. The self-calibration: an `ok` pair's measurement of the disparity offset. Beyond
        //    its noise the offset is applied from the next frame on, and at the first
        //    correction this frame's step is measured at it too.
        //    Before the first correction, a step whose pairs so far show an offset is reported
        //    at it (`SelfCal::provisional`); the trajectory, the velocity and the window stay
        //    in the geometry at work (the window's edges are rescaled from it at the first
        //    correction; without the window its warning names the frames left at the told
        //    scale).
        let mut provisional = None;
        if est.ok() {
            let frame = self.trajectory.len();
            let m = est.offset_measurement;
            let correction = self.selfcal.as_mut().and_then(|s| s.observe(frame, m));
            if let Some(c) = correction {
                if let (Some(added), Some(m)) = (c.first_added, m) {
                    let at = m.motion_at(&added);
                    rect_motion = Some(at);
                    est.motion = Motion(self.frontend.motion_to_physical(&at));
                }
                self.apply_disparity_offset(c.offsets, [&mut cur, &mut reference]);
            } else if let (Some(s), Some(m)) = (&mut self.selfcal, m) {
                provisional = s
                    .provisional()
                    .map(|p| Motion(self.frontend.motion_to_physical(&m.motion_at(&p))));
            }
        }
        // 5. The trajectory and the keyframe.
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        let kf_pose = self.trajectory.get(self.keyframe).copied().unwrap_or(last);
        est.reference_frame = self.keyframe;
        let (pose, keep_keyframe) = match rect_motion {
            Some(m) => {
                self.velocity = Some(if span > 1 {
                    power(&m, 1.0 / span as f64)
                } else {
                    m
                });
                // Measured against the keyframe; below the flow threshold the keyframe stays.
                (
                    kf_pose.then(&est.motion.to_pose()),
                    est.mean_flow < self.frontend.params().keyframe.min_flow_px,
                )
            }
            // Lost: carry on at constant velocity so the path does not jump back, and
            // re-initialise on this frame.
            None => {
                let v = self.velocity.map_or(Isometry3::identity(), |v| {
                    self.frontend.motion_to_physical(&v)
                });
                (last.then(&Motion(v).to_pose()), false)
            }
        };
        let reported = provisional.map(|p| kf_pose.then(&p.to_pose()));
        if est.ok() {
            // Report the step from the previous frame, whatever the keyframe.
            est.motion = Pose(last.0.inverse() * reported.unwrap_or(pose).0).to_motion();
        }
        self.trajectory.push(pose);
        self.statuses.push(est.status);
        let tracked_fraction = est.num_inliers as f64 / reference.feats.len().max(1) as f64;
        if keep_keyframe {
            self.spare = cur;
            self.reference = Some(reference);
        } else {
            self.spare = reference;
            self.reference = Some(cur);
            self.keyframe = self.trajectory.len() - 1;
        }
        // 6. The window: at a keyframe, the bundle adjustment rewrites the window's poses.
        if let Some(w) = &mut self.window {
            let frame = self.trajectory.len() - 1;
            w.push(
                &mut self.frontend,
                &mut self.trajectory,
                WindowInput {
                    frame,
                    ok: est.ok(),
                    mean_flow: est.mean_flow,
                    tracked_fraction,
                    covariance: est.model_covariance,
                    data: if keep_keyframe {
                        None
                    } else {
                        self.reference.as_ref()
                    },
                },
            )?;
        }
        Ok(Some(est))
    }

    /// The rows' correction of the self-calibration, on the first pair (`cur`, processed
    /// from `left`, `right`) measured by `health`: when its rows are off by more than
    /// `selfcal.min_row_correction_px` the right camera's turn they show is applied to the
    /// rig, the pipeline rectifies with the turned rig from now on, and `cur` is processed
    /// again. A correction that leaves the rows off by as much as before is undone. Returns
    /// the correction made and whether the rows fit after it (`None`: none made).
    fn correct_rows(
        &mut self,
        health: &CalibrationHealth,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        cur: &mut FrameData,
    ) -> Result<Option<(RowCorrection, bool)>> {
        let Some(selfcal) = &self.selfcal else {
            return Ok(None);
        };
        let g = self.frontend.geometry();
        let min_px = selfcal.params().min_row_correction_px;
        let Some(mut c) = health
            .row_fit
            .as_ref()
            .and_then(|f| RowCorrection::from_fit(f, &g, self.rig.right.fy, min_px))
        else {
            return Ok(None);
        };
        let turned = c.apply(&self.rig, &self.frontend.r_rect_right());
        self.restart_with(&turned, left, right, cur)?;
        let after = self.frontend.check_rows(cur)?;
        if after.warning.is_some() && after.row_offset_px.abs() >= health.row_offset_px.abs() {
            // The turn did not bring the rows together: back to the rig as given.
            let given = self.rig;
            self.restart_with(&given, left, right, cur)?;
            return Ok(None);
        }
        c.rows_after_px = after.row_offset_px;
        if let Some(s) = &mut self.selfcal {
            s.set_rows(c);
        }
        self.rows_rig = Some(turned);
        Ok(Some((c, after.warning.is_none())))
    }

    /// Rectifies with `rig` from now on and processes the first pair (`left`, `right`) into
    /// `cur` again; nothing is in the window yet, so it starts afresh in the new rectified
    /// frame.
    fn restart_with(
        &mut self,
        rig: &StereoRig,
        left: &ImageView<'_>,
        right: &ImageView<'_>,
        cur: &mut FrameData,
    ) -> Result<()> {
        self.frontend.set_rig(rig)?;
        if let Some(w) = &mut self.window {
            **w = Window::new(self.frontend.params().window, &self.frontend);
        }
        self.frontend.process(left, right, cur)
    }

    /// Works with the disparity offset and its growth (δ, κ) from now on: the front end's and
    /// the window's geometry, and the 3-D points of the two frames at hand, triangulated
    /// again from their observations (the poses stay: no jump). It runs before the pose of
    /// the frame whose pair led to it is written, which is placed after the frames the window
    /// rescaled; at the first correction its step is measured at the new offsets
    /// ([`super::selfcal::Correction::first_added`]).
    fn apply_disparity_offset(&mut self, offsets: Vector2<f64>, frames: [&mut FrameData; 2]) {
        self.frontend.set_disparity_offset(offsets[0], offsets[1]);
        let g = self.frontend.geometry();
        // Without the window the step being measured is the first with the new scale.
        let from = match &mut self.window {
            Some(w) => w.set_geometry(g, &mut self.trajectory),
            None => self.trajectory.len(),
        };
        self.rescaled_from.get_or_insert(from);
        for frame in frames {
            for f in frame.feats.iter_mut() {
                let d = f.obs.u - f.obs.ur;
                if let Some(p) = crate::geometry::triangulate::triangulate(&g, f.obs.u, f.obs.v, d)
                {
                    f.p = p;
                }
            }
        }
    }

    /// A repeated pair: the previous pose again (see [`PoseEstimate::repeated`]).
    fn repeat(&mut self) -> Result<PoseEstimate> {
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        self.trajectory.push(last);
        self.statuses.push(TrackingStatus::Ok);
        let frame = self.trajectory.len() - 1;
        if let Some(w) = &mut self.window {
            w.repeat(frame);
        }
        Ok(PoseEstimate::repeated(self.keyframe))
    }

    /// Poses `T_0_i` of the left camera, one per processed frame: the window's refined poses
    /// where it has refined them (the first [`StereoOdometry::final_frames`] no longer
    /// change).
    pub fn trajectory(&self) -> &[Pose] {
        &self.trajectory
    }

    /// How many of the first frames are final: their poses in [`StereoOdometry::trajectory`]
    /// no longer change. Without the window (`window.size = 0`) every frame is final at
    /// once; with it, a frame's pose is refined while its keyframe is in the window.
    pub fn final_frames(&self) -> usize {
        self.window
            .as_ref()
            .map_or(self.trajectory.len(), |w| w.final_frames())
    }

    /// Status of each processed frame (the first is `Ok`).
    pub fn statuses(&self) -> &[TrackingStatus] {
        &self.statuses
    }

    /// Records a frame that could not be read (or was dropped) so that the trajectory keeps
    /// one pose per input frame: its pose is extrapolated at constant velocity, the frame is
    /// `lost`, and tracking re-initialises on the next pair.
    pub fn skip_frame(&mut self) {
        let last = *self.trajectory.last().unwrap_or(&Pose::identity());
        let pose = match (self.trajectory.is_empty(), self.velocity) {
            (true, _) => self.origin.take().unwrap_or(last),
            (false, Some(v)) => last.then(&Motion(self.frontend.motion_to_physical(&v)).to_pose()),
            (false, None) => last,
        };
        self.trajectory.push(pose);
        self.statuses.push(TrackingStatus::Lost);
        if let Some(w) = &mut self.window {
            w.flush(self.trajectory.len());
        }
        // The next pair is measured against the same reference, over one more frame.
        if self.reference.is_some() {
            self.skipped += 1;
        }
    }

    /// Restarts tracking with the next frame placed at `pose` (e.g. the last pose of an
    /// interrupted run).
    pub fn resume_from(&mut self, pose: Pose) {
        self.reset();
        self.origin = Some(pose);
    }

    /// Forgets the reference frame and velocity; the trajectory continues from its last pose.
    pub fn reset(&mut self) {
        self.reference = None;
        self.velocity = None;
        if let Some(w) = &mut self.window {
            w.flush(self.trajectory.len());
        }
    }
}

/// `m` raised to the power `k` along its screw (rotation angle and translation scaled by `k`;
/// exact for the constant-velocity use here up to the screw's pitch).
fn power(m: &Isometry3<f64>, k: f64) -> Isometry3<f64> {
    let r = nalgebra::UnitQuaternion::from_scaled_axis(m.rotation.scaled_axis() * k);
    Isometry3::from_parts((m.translation.vector * k).into(), r)
}
