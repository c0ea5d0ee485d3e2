//! Feature tracking across frames (temporal.track) on a synthetic drive: tracks are followed,
//! so each frame has more correspondences than re-detection gives, and the path is as accurate;
//! on the bumpy demo drive the tracks survive the prediction errors.

use nalgebra::Vector3;
use stereovo::io::eval::evaluate;
use stereovo::{Params, StereoOdometry};

mod common;

#[test]
fn tracks_give_more_matches_and_an_accurate_path() {
    // The shared synthetic drive: 10 frames forward while turning.
    let (rig, seq) = common::synthetic_drive(10, 0.3, Vector3::new(0.2, 0.0, 1.5), 5);
    let run = |track: bool| {
        let mut p = Params::default();
        p.temporal.track = track;
        let mut vo = StereoOdometry::new(&rig, &p).unwrap();
        let mut matches = Vec::new();
        for (l, r) in seq.left.iter().zip(&seq.right) {
            if let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() {
                assert!(e.ok(), "{e:?}");
                matches.push(e.num_matches);
            }
        }
        let ev = evaluate(&seq.poses, vo.trajectory()).unwrap();
        (matches, ev)
    };
    let (m_det, ev_det) = run(false);
    let (m_trk, ev_trk) = run(true);
    println!(
        "re-detected: matches {m_det:?}, drift {:.4} %, final rot {:.4} deg",
        ev_det.final_drift_percent, ev_det.final_rotation_error_deg
    );
    println!(
        "tracked:     matches {m_trk:?}, drift {:.4} %, final rot {:.4} deg",
        ev_trk.final_drift_percent, ev_trk.final_rotation_error_deg
    );
    // The first pair has no motion prior and is matched by descriptors in both modes.
    assert_eq!(m_det[0], m_trk[0]);
    // From the second pair on, tracks carry more correspondences than re-detection.
    let (sd, st): (usize, usize) = (m_det[1..].iter().sum(), m_trk[1..].iter().sum());
    assert!(st > sd, "tracked {st} vs re-detected {sd}");
    // Measured (13.6 cm path, the defaults: the sliding window on): drift 0.125 % / 0.155 %,
    // final rotation 0.0090 / 0.0093 deg for re-detection / tracking (tracking has ~1.4 times
    // the matches); frame to frame 0.202 % / 0.162 %, 0.0135 / 0.0086 deg; bounds about 3x.
    for ev in [&ev_det, &ev_trk] {
        assert!(ev.final_drift_percent < 0.6, "{ev:?}");
        assert!(ev.final_rotation_error_deg < 0.035, "{ev:?}");
    }
}

#[test]
fn tracks_survive_the_demo_rovers_bumps() {
    // The embedded demo (paper rig, f = 1828 px) pitches and bobs, so the constant-velocity
    // prediction is off by a few pixels on some frames. Measured inliers per frame with the
    // 5 px track bound: 541 at the fewest from frame 3 on; a 3 px bound lost 98 % of the
    // tracks on frames 12-13 (descriptor fallback, 276 inliers) and doubled the final drift.
    // 64 px buckets (the paper-rig tuning these figures were measured with; the default
    // derives 90 px and gives ~360 inliers a frame).
    let seq = stereovo::synth::demo_sequence(16);
    let mut p = Params::default();
    p.harris.bucket_size = Some(64);
    let mut vo = StereoOdometry::new(&seq.rig, &p).unwrap();
    let mut inliers = Vec::new();
    for (l, r) in seq.left.iter().zip(&seq.right) {
        if let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() {
            assert!(e.ok(), "{e:?}");
            inliers.push(e.num_inliers);
        }
    }
    println!("inliers per frame: {inliers:?}");
    let fewest = inliers[2..].iter().min().copied().unwrap_or(0);
    assert!(fewest >= 450, "{inliers:?}");
    let ev = evaluate(&seq.poses, vo.trajectory()).unwrap();
    println!(
        "drift {:.4} %, {:.5} deg per frame",
        ev.final_drift_percent, ev.mean_rpe_rotation_deg
    );
    // Measured with the defaults (the sliding window on) 0.014 % / 0.0011 deg per frame;
    // frame to frame 0.030 % / 0.0012 deg.
    assert!(ev.final_drift_percent < 0.06, "{ev:?}");
}
