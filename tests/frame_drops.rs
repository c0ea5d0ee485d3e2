//! Recordings that repeat and drop frames, on the rendered car drive's first 90° turn
//! (drive frames 180-330; `examples/frame_drops` runs the same cases over longer stretches).
//! A repeated pair must cost no step and leave the rest of the run bit for bit as it was; with
//! only every third frame (3-4 m steps through the turn, the prediction missing the turn's
//! start), almost every frame must still be `ok`, and none wrong; with every fifth frame
//! (4-5 m steps, where most near corners are not detected again at the same points) and
//! every sixth, at least 95 % of them; with every tenth (7-11 m steps), nearly all, none
//! wrong; and a cold start at 5 m steps is `ok` from its first pair.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use stereovo::synth::drives::{car_drive, Drive};
use stereovo::{GrayImage, Params, Pose, StereoOdometry};

fn drive() -> &'static Drive {
    static D: OnceLock<Drive> = OnceLock::new();
    D.get_or_init(|| car_drive(330))
}

/// Drive frame `i`, rendered once for all the tests.
fn frame(i: usize) -> (GrayImage, GrayImage) {
    static C: OnceLock<Mutex<HashMap<usize, (GrayImage, GrayImage)>>> = OnceLock::new();
    let cache = C.get_or_init(Default::default);
    if let Some(f) = cache.lock().unwrap().get(&i) {
        return f.clone();
    }
    let f = drive().frame(i).unwrap();
    cache.lock().unwrap().insert(i, f.clone());
    f
}

/// Runs the drive frames `idx` in order: the odometry and each frame's estimate.
fn run(idx: &[usize]) -> (StereoOdometry, Vec<Option<stereovo::PoseEstimate>>) {
    let mut vo = StereoOdometry::new(&drive().rig, &Params::default()).unwrap();
    let est = idx
        .iter()
        .map(|&i| {
            let (l, r) = frame(i);
            vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap()
        })
        .collect();
    (vo, est)
}

#[test]
fn a_repeated_pair_costs_no_step() {
    let plain: Vec<usize> = (180..240).collect();
    // The 20th, 40th and 60th pairs twice.
    let repeated: Vec<usize> = plain
        .iter()
        .flat_map(|&i| std::iter::repeat_n(i, if (i - 180) % 20 == 19 { 2 } else { 1 }))
        .collect();
    let (vo_a, _) = run(&plain);
    let (vo_b, est) = run(&repeated);
    let mut k = 0;
    for (n, e) in est.iter().enumerate() {
        let Some(e) = e else { continue };
        assert!(e.ok(), "frame {n}: {e:?}");
        let again = n > 0 && repeated[n] == repeated[n - 1];
        assert_eq!(e.repeated, again, "frame {n}");
        if again {
            assert_eq!(e.motion.to_pose().0, Pose::identity().0, "frame {n}");
        }
    }
    // The other frames' poses are those of the run without the repeats, bit for bit.
    let b = vo_b.trajectory();
    for (n, p) in b.iter().enumerate() {
        if n > 0 && repeated[n] == repeated[n - 1] {
            assert_eq!(p.0, b[n - 1].0);
            continue;
        }
        assert_eq!(p.0, vo_a.trajectory()[k].0, "frame {n}");
        k += 1;
    }
    assert_eq!(k, plain.len());
}

#[test]
fn bad_input_repeated_is_an_error_each_time() {
    let mut vo = StereoOdometry::new(&drive().rig, &Params::default()).unwrap();
    for i in [180, 181] {
        let (l, r) = frame(i);
        vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap();
    }
    let (l, r) = frame(182);
    let (w, h) = (l.width(), l.height() - 8);
    let (lc, rc) = (&l.as_slice()[..w * h], &r.as_slice()[..w * h]);
    for _ in 0..2 {
        let e = vo.process(
            &stereovo::ImageView::new(lc, w, h).unwrap(),
            &stereovo::ImageView::new(rc, w, h).unwrap(),
        );
        assert!(e.is_err(), "{e:?}");
    }
    // The pair before the bad ones, again: measured, not taken for a repeat of it.
    let (l, r) = frame(181);
    let e = vo
        .process(&l.view().unwrap(), &r.view().unwrap())
        .unwrap()
        .unwrap();
    assert!(!e.repeated, "the bad pairs came between: {e:?}");
}

/// How far the step `e` reports is from the true one between drive frames `from` and `to`,
/// and the true step's length.
fn step_error(poses: &[Pose], from: usize, to: usize, e: &stereovo::PoseEstimate) -> (f64, f64) {
    let truth = poses[from].0.inverse() * poses[to].0;
    let err = (e.motion.to_pose().0.inverse() * truth)
        .translation
        .vector
        .norm();
    (err, truth.translation.vector.norm())
}

/// Feeds the drive frames `idx` and checks every `ok` step against the true one (within 10 %
/// of its length); returns how many of the measured frames were `ok`, how many of them the
/// guided tracking placed, and how many were measured.
fn ok_skipping(idx: &[usize]) -> (usize, usize, usize) {
    ok_steps(idx, &run(idx).1)
}

/// As [`ok_skipping`], on the estimates `est` of the drive frames `idx`.
fn ok_steps(idx: &[usize], est: &[Option<stereovo::PoseEstimate>]) -> (usize, usize, usize) {
    let (mut ok, mut guided) = (0, 0);
    let poses = &drive().poses;
    for (n, e) in est.iter().enumerate() {
        let Some(e) = e.as_ref().filter(|e| e.ok()) else {
            continue;
        };
        ok += 1;
        guided += e.check.guided as usize;
        let (err, len) = step_error(poses, idx[n - 1], idx[n], e);
        assert!(
            err <= 0.1 * len,
            "frame {n}: ok but {err:.3} m off a {len:.3} m step"
        );
    }
    let frames = idx.len() - 1;
    eprintln!("{ok} of {frames} ok, {guided} placed by guided tracking");
    (ok, guided, frames)
}

#[test]
fn every_third_frame_through_a_turn() {
    // Measured: 49 of 49 ok (2 placed by the guided tracking), no step more than 0.8 % off.
    // Without the guided tracking and the agreeing re-match, 15 of 79 were ok over 240 drive
    // frames; without the step hypotheses, the second pair (no velocity yet) failed.
    let idx: Vec<usize> = (180..330).step_by(3).collect();
    let (ok, guided, frames) = ok_skipping(&idx);
    assert!(ok >= 48, "{ok} of {frames} ok");
    assert!(guided >= 1, "the turn needs the guided tracking");
}

#[test]
fn every_fifth_frame_through_a_turn() {
    // Measured: 29 of 29 ok, 2 placed by tracking from a seed (the first pair, with no
    // velocity yet, and the frame where the turn tightens), no step more than 1.1 % off.
    // Without the seeds, 26 of 29 were ok.
    let idx: Vec<usize> = (180..330).step_by(5).collect();
    let (ok, guided, frames) = ok_skipping(&idx);
    assert!(ok * 100 >= 95 * frames, "{ok} of {frames} ok");
    assert!(guided >= 1, "the first pair needs a seed");
}

#[test]
fn a_cold_start_at_five_metre_steps_is_ok_from_the_first_pair() {
    // The drive's start fed every 5th frame (5.3-5.8 m steps) from a cold start: no velocity,
    // and near corners grown 1.3-1.7x, which single-scale Harris does not detect again at the
    // same points. Measured: 29 of 29 ok, the first placed by tracking from the multi-scale
    // matches' seed (63 inliers, 9 mm off a 5.32 m step); without them (`scale_space.enabled
    // = false`) the first three pairs were `degenerate`.
    let idx: Vec<usize> = (0..150).step_by(5).collect();
    let (_, est) = run(&idx);
    let first = est[1].as_ref().unwrap();
    assert!(first.ok() && first.check.guided, "{first:?}");
    let (ok, _, frames) = ok_steps(&idx, &est);
    assert!(ok == frames, "{ok} of {frames} ok");
}

#[test]
fn every_sixth_frame_through_a_turn() {
    // 4.5-5 m steps, where only 10-20 % of the reference's features survive tracking. The
    // sixth frame (drive 210) measured 4.97 m for a 4.48 m step from 21 of 42 tracks: far
    // points (Z 50-110 m) fit any step along the view, and they with a few bad near tracks
    // outnumbered the near points that measure it (those agree, among the rejected matches,
    // on a motion nearer the prediction: the rival check). Measured: 23 of 24 ok, none wrong,
    // with the tracking from the prediction and the seeds coarse to fine; 21 of 24 with it at
    // full resolution from the seeds only.
    let idx: Vec<usize> = (180..330).step_by(6).collect();
    let (ok, _, frames) = ok_skipping(&idx);
    assert!(ok * 100 >= 95 * frames, "{ok} of {frames} ok");
}

#[test]
fn every_tenth_frame_through_a_turn() {
    // 7-11 m steps: some 60 % of the reference's features leave the view, and a near point's
    // match lands 2-5 px from where the true motion puts it (its depth noise carried over
    // the step). Measured: 14 of 14 ok, none wrong, all placed by tracking from the prediction
    // or a seed, coarse to fine, with the inlier test following that noise (10 of 14 with the
    // multi-scale matches' seed but without the multi-scale features followed, 8 of 14
    // without either); none of the 14 without them.
    let idx: Vec<usize> = (180..330).step_by(10).collect();
    let (ok, guided, frames) = ok_skipping(&idx);
    assert!(ok >= 13, "{ok} of {frames} ok");
    assert!(guided >= 6, "{guided} of {ok} placed by seeds");
}

#[test]
fn the_rover_fed_every_fifth_frame_past_the_far_wall() {
    // The paper's rig (cm) on its rover drive, frames 250-295 fed every 5th (15-20 cm steps).
    // At drive 280 and 290 the gravel's corners are not matched again at that step, and the
    // inliers are points of the far wall (17-19 m, which fix the rotation but hardly the
    // translation) with two near ones, or none: 35 and 33 inliers that put the steps 5.0 cm
    // off 17.3 cm and 3.0 cm off 19.6 cm, with no other check firing. The translation resting
    // on a few points (`SelfCheck::thin_translation`: without the three that inform it most,
    // sigmas of 1.3 and 1.1 cm) sends both to be measured again, and tracking from the seeds
    // (the prediction among them) finds the gravel: 138 and 114 inliers. Measured: 9 of 9 ok
    // (the check fired on the last 5), the worst step 0.2 % off; drift 0.09 %.
    let d = stereovo::synth::drives::rover_drive(296);
    let mut vo = StereoOdometry::new(&d.rig, &Params::default()).unwrap();
    let idx: Vec<usize> = (250..296).step_by(5).collect();
    let (mut ok, mut thin) = (0, 0);
    for (n, &i) in idx.iter().enumerate() {
        let (l, r) = d.frame(i).unwrap();
        let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() else {
            continue;
        };
        thin += e.check.thin_translation as usize;
        if !e.ok() {
            continue;
        }
        ok += 1;
        let (err, len) = step_error(&d.poses, idx[n - 1], i, &e);
        assert!(
            err <= 0.1 * len,
            "drive {i}: ok but {err:.2} cm off a {len:.2} cm step ({:?})",
            e.check
        );
    }
    assert!(ok >= 8, "{ok} of {} ok", idx.len() - 1);
    assert!(thin >= 2, "the thin translation fired on {thin} frames");
}

/// Feeds the rover drive's frames `idx` from a cold start and checks every `ok` step
/// against the true one (within 10 % of its length): the estimates, by drive frame.
fn rover_steps(idx: &[usize]) -> HashMap<usize, stereovo::PoseEstimate> {
    let d = stereovo::synth::drives::rover_drive(idx.last().map_or(0, |&i| i + 1));
    let mut vo = StereoOdometry::new(&d.rig, &Params::default()).unwrap();
    let mut out = HashMap::new();
    for (n, &i) in idx.iter().enumerate() {
        let (l, r) = d.frame(i).unwrap();
        let Some(e) = vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap() else {
            continue;
        };
        if e.ok() {
            let (err, len) = step_error(&d.poses, idx[n - 1], i, &e);
            assert!(
                err <= 0.1 * len,
                "drive {i}: ok but {err:.2} cm off a {len:.2} cm step ({:?})",
                e.check
            );
        }
        out.insert(i, e);
    }
    out
}

#[test]
fn the_rover_fed_every_fifteenth_frame_past_a_brick_box() {
    // The paper's rig on its rover drive from a cold start, fed every 15th frame (30-60 cm
    // steps). At drive 120 the prediction's tracking fails, and the full re-match holds 15
    // inliers, its translation resting on a few points, 17 cm off. Tracked from it, 47 of 47
    // features agreed with it on a brick box 2.5 m ahead (periodic: tracking converges near
    // wherever it starts), so it was `ok` 19.3 cm off a 59.3 cm step. Tracked from the seeds
    // (the prediction and that re-match among them), the features hold at several motions,
    // all of each an inlier: 54 at the true one and 46 at one 4.3 cm from it, beyond what
    // their covariances allow, so the frame is ambiguous and `degenerate`. Measured: 6 of 8
    // ok (drive 90 and 120 `degenerate`), no step more than 0.2 % off.
    let idx: Vec<usize> = (0..121).step_by(15).collect();
    let est = rover_steps(&idx);
    let e = &est[&120];
    assert!(e.ok() || e.reason.contains("ambiguous"), "{e:?}");
    let ok = est.values().filter(|e| e.ok()).count();
    assert!(ok >= 6, "{ok} of {} ok", idx.len() - 1);
}

#[test]
fn the_rover_fed_every_tenth_frame_from_a_cold_start_into_its_turn() {
    // 30-40 cm steps, turning 2-9° a step before the turn and 25-29° in it. Without a
    // prediction the descriptors are matched within 250 px of where a feature was, and a turn
    // of 7.8° moves the whole view that far on the paper's rig (f = 1828 px): the cold start
    // (8.9° and 33 cm) found no consensus of six matches and so no seed, and in the turn none
    // either. The sweep of turns (matching under turns of 7.8°, 15.6°, ... both ways, when
    // nothing else gives a seed) gives them. Measured: drive 10 ok (83 inliers, 0.08 cm off
    // 33.0), drive 150 ok (29 inliers, 0.01 cm off 23.8, a 24.6° turn), 13 of 15 ok (drive 110
    // ambiguous, 140, a 29° turn, `degenerate`); before, drive 10 and 150 were `degenerate`.
    let idx: Vec<usize> = (0..151).step_by(10).collect();
    let est = rover_steps(&idx);
    for i in [10, 150] {
        assert!(est[&i].ok(), "drive {i}: {:?}", est[&i]);
    }
    let ok = est.values().filter(|e| e.ok()).count();
    assert!(ok >= 12, "{ok} of {} ok", idx.len() - 1);
}

#[test]
fn a_cold_start_whose_re_match_is_wrong_is_placed_by_the_seeds() {
    // The rover from a cold start at drive 120, fed every 10th frame. At drive 130 (a 36.5 cm
    // step into the turn) the first measurement's translation rests on a few points, and the
    // full re-match holds 19 of 32 matches 22.7 cm off; tracked from it, 61 of 61 features
    // agree with it on the brick boxes. Without a prediction nothing contradicted it and it
    // was `ok` 62 % off. Now it is one seed among the others: tracked from a descriptor seed,
    // 85 features hold at the true motion (measured: 0.02 cm off).
    let est = rover_steps(&[120, 130, 140, 150]);
    assert!(est[&130].ok(), "{:?}", est[&130]);
}
