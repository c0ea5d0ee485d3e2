//! The CLI end to end on a small synthetic recording written to a temporary folder: a full run,
//! an interrupted run resumed with --resume, and corrupt image files (skip or stop).

use std::path::{Path, PathBuf};

mod common;

use nalgebra::{Matrix3, Vector3};
use stereovo::base::image::save_gray;
use stereovo::cli::{main_with_args, main_with_interrupt};
use stereovo::geometry::pose::iso_from_rt;
use stereovo::io::calib::rig_to_toml;
use stereovo::io::trajectory::{load_trajectory, save_trajectory, TrajectoryFormat};

/// The shared synthetic drive (8 frames forward while turning) written as a recording.
fn recording(dir: &Path) -> Vec<stereovo::Pose> {
    let (rig, seq) = common::synthetic_drive(8, 0.2, Vector3::new(0.3, 0.0, 2.0), 3);
    for side in ["left", "right"] {
        std::fs::create_dir_all(dir.join(side)).unwrap();
    }
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        save_gray(l, &dir.join(format!("left/{i:06}.png"))).unwrap();
        save_gray(r, &dir.join(format!("right/{i:06}.png"))).unwrap();
    }
    std::fs::write(dir.join("rig.toml"), rig_to_toml(&rig)).unwrap();
    seq.poses
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("stereovo-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(dir: &Path, out: &Path, extra: &[&str]) -> i32 {
    main_with_args(run_args(dir, out, extra))
}

fn run_args(dir: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = ["stereovo", "run", "--quiet", "--calib"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    for a in [
        dir.join("rig.toml"),
        PathBuf::from("--left"),
        dir.join("left"),
        PathBuf::from("--right"),
        dir.join("right"),
        PathBuf::from("--out"),
        out.to_path_buf(),
    ] {
        args.push(a.display().to_string());
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

#[test]
fn full_run_interrupted_run_and_corrupt_images() {
    let dir = tmpdir("rec");
    let gt = recording(&dir);
    let out = dir.join("est.txt");
    assert_eq!(
        run(
            &dir,
            &out,
            &["--log", dir.join("log.csv").to_str().unwrap()]
        ),
        0
    );
    let (full, _) = load_trajectory(&out).unwrap();
    assert_eq!(full.len(), 8);
    let ev = stereovo::io::eval::evaluate(&gt, &full).unwrap();
    // Measured: ~0.05 % drift on this 14 cm path; bound 10x.
    assert!(ev.final_drift_percent < 1.0, "{ev}");
    assert!(
        !dir.join("est.txt.partial").exists(),
        "partial file renamed at the end"
    );

    // Interrupted before the 5th frame (as Ctrl-C would): exit 130, the partial file holds
    // the 4 frames done, the window's too; --resume finishes the run from them.
    let out2 = dir.join("est2.txt");
    let partial = dir.join("est2.txt.partial");
    let asked = std::cell::Cell::new(0);
    let code = main_with_interrupt(run_args(&dir, &out2, &[]), &|| {
        asked.set(asked.get() + 1);
        asked.get() > 4
    });
    assert_eq!(code, 130);
    let (kept, _) = load_trajectory(&partial).unwrap();
    assert_eq!(kept.len(), 4, "the frames done before the interruption");
    assert!(
        dir.join("est2.txt.partial.toml").is_file(),
        "the run's record"
    );
    assert!(!out2.exists());
    assert_eq!(run(&dir, &out2, &["--resume"]), 0);
    let (resumed, _) = load_trajectory(&out2).unwrap();
    assert_eq!(resumed.len(), 8);
    for (a, b) in kept.iter().zip(&resumed[..4]) {
        assert!(
            (a.matrix() - b.matrix()).amax() < 1e-8,
            "kept poses are unchanged"
        );
    }
    assert!(!partial.exists() && !dir.join("est2.txt.partial.toml").exists());
    let ev = stereovo::io::eval::evaluate(&gt, &resumed).unwrap();
    assert!(ev.final_drift_percent < 1.0, "resumed run: {ev}");

    // A corrupt image: skipped (and logged) by default, or the run stops naming the file.
    std::fs::write(dir.join("left/000005.png"), b"not a png").unwrap();
    let out3 = dir.join("est3.txt");
    let log3 = dir.join("log3.csv");
    assert_eq!(run(&dir, &out3, &["--log", log3.to_str().unwrap()]), 0);
    // One line per input frame: the unreadable frame gets the extrapolated pose, so every
    // later line still belongs to its ground-truth frame.
    let (skipping, _) = load_trajectory(&out3).unwrap();
    assert_eq!(skipping.len(), 8);
    let ev = stereovo::io::eval::evaluate(&gt, &skipping).unwrap();
    // Frame 6 is measured against frame 4, over two intervals; bound as for the full run.
    assert!(ev.final_drift_percent < 1.0, "with a skipped frame: {ev}");
    assert!(std::fs::read_to_string(&log3)
        .unwrap()
        .contains("5,unreadable"));
    let out4 = dir.join("est4.txt");
    assert_eq!(run(&dir, &out4, &["--on-bad-image", "stop"]), 1);
    assert_eq!(
        load_trajectory(&dir.join("est4.txt.partial"))
            .unwrap()
            .0
            .len(),
        5,
        "frames before the bad one are kept"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn swapped_cameras_are_an_error() {
    let dir = tmpdir("swap");
    recording(&dir);
    let args: Vec<String> = [
        "stereovo".into(),
        "run".into(),
        "--quiet".into(),
        "--calib".into(),
        dir.join("rig.toml").display().to_string(),
        "--left".into(),
        dir.join("right").display().to_string(),
        "--right".into(),
        dir.join("left").display().to_string(),
        "--out".into(),
        dir.join("est.txt").display().to_string(),
    ]
    .to_vec();
    assert_eq!(main_with_args(args), 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_arguments_fail_cleanly() {
    let dir = tmpdir("bad");
    let out = dir.join("o.txt");
    // Missing folders and unknown calibration files are errors with exit code 1, never panics.
    let code = main_with_args(
        [
            "stereovo",
            "run",
            "--calib",
            "/nonexistent/calib.txt",
            "--left",
            "/nonexistent/l",
            "--right",
            "/nonexistent/r",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect(),
    );
    assert_eq!(code, 1);
    assert_eq!(
        main_with_args(vec!["stereovo".into(), "frobnicate".into()]),
        2
    );
    assert_eq!(
        main_with_args(vec![
            "stereovo".into(),
            "demo".into(),
            "--frames".into(),
            "1".into()
        ]),
        1
    );
}

#[test]
fn closed_stdout_is_not_a_panic() {
    // `stereovo eval ... | head -1`: once the reader is gone, writes fail with EPIPE; the tool
    // must stop quietly instead of panicking in println!.
    let dir = tmpdir("pipe");
    let poses: Vec<stereovo::Pose> = (0..5)
        .map(|i| {
            stereovo::Pose(iso_from_rt(
                &Matrix3::identity(),
                &Vector3::new(0.0, 0.0, i as f64),
            ))
        })
        .collect();
    let traj = dir.join("t.txt");
    save_trajectory(&traj, &poses, TrajectoryFormat::Kitti, None).unwrap();
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_stereovo"))
        .args(["eval", "--gt"])
        .arg(&traj)
        .arg("--est")
        .arg(&traj)
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}

#[test]
fn eval_over_a_frame_range() {
    // An estimate whose first step is 10 % too long and then exact: the whole run drifts, the
    // range from frame 1 on (re-based there) does not; a range past the end is an error.
    let dir = tmpdir("range");
    let step = |i: usize, first: f64| {
        stereovo::Pose(iso_from_rt(
            &Matrix3::identity(),
            &Vector3::new(0.0, 0.0, if i == 0 { 0.0 } else { first + (i - 1) as f64 }),
        ))
    };
    let gt: Vec<_> = (0..6).map(|i| step(i, 1.0)).collect();
    let est: Vec<_> = (0..6).map(|i| step(i, 1.1)).collect();
    let (g, e) = (dir.join("gt.txt"), dir.join("est.txt"));
    save_trajectory(&g, &gt, TrajectoryFormat::Kitti, None).unwrap();
    save_trajectory(&e, &est, TrajectoryFormat::Kitti, None).unwrap();
    let eval = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_stereovo"))
            .args(["eval", "--gt"])
            .arg(&g)
            .arg("--est")
            .arg(&e)
            .args(extra)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let drift = |s: &str| -> f64 {
        let line = s.lines().find(|l| l.starts_with("final drift")).unwrap();
        line.split_whitespace().nth(2).unwrap().parse().unwrap()
    };
    let (code, full, _) = eval(&[]);
    assert_eq!(code, Some(0));
    assert!((drift(&full) - 2.0).abs() < 1e-3, "{full}"); // 0.1 of 5
    let (code, tail, _) = eval(&["--from", "1"]);
    assert_eq!(code, Some(0));
    assert!(tail.starts_with("frames                      5"), "{tail}");
    assert!(drift(&tail).abs() < 1e-6, "{tail}");
    let (code, _, err) = eval(&["--from", "2", "--to", "9"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("frame range"), "{err}");
}

#[test]
fn save_rig_writes_a_rig_that_reads_back_and_never_onto_an_input() {
    let dir = tmpdir("save-rig");
    recording(&dir);
    let (out, saved) = (dir.join("est.txt"), dir.join("refined.toml"));
    let saved_s = saved.to_str().unwrap();
    assert_eq!(run(&dir, &out, &["--save-rig", saved_s]), 0);
    // 8 frames are too few to correct anything (selfcal.min_pairs): the rig as given.
    let given = stereovo::io::calib::load_rig(&dir.join("rig.toml"), None, None).unwrap();
    let refined = stereovo::io::calib::load_rig(&saved, None, None).unwrap();
    assert!((refined.right.cx - given.right.cx).abs() < 1e-9);
    // Given back with the correction off, it runs.
    std::fs::remove_file(&out).unwrap();
    let mut args = run_args(&dir, &out, &["--no-selfcal"]);
    let calib = args.iter().position(|a| a == "--calib").unwrap() + 1;
    args[calib] = saved_s.to_string();
    assert_eq!(main_with_args(args), 0);
    // --save-rig onto the calibration is refused before anything runs.
    std::fs::remove_file(&out).unwrap();
    let rig = dir.join("rig.toml");
    let before = std::fs::read(&rig).unwrap();
    assert_eq!(run(&dir, &out, &["--save-rig", rig.to_str().unwrap()]), 1);
    assert_eq!(std::fs::read(&rig).unwrap(), before);
    assert!(!out.exists());
}

#[test]
fn params_file_and_flags_over_it() {
    let dir = tmpdir("params");
    recording(&dir);
    let args = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let defaults = dir.join("defaults.toml");
    let code = main_with_args(args(&[
        "stereovo",
        "params",
        "--out",
        defaults.to_str().unwrap(),
    ]));
    assert_eq!(code, 0);
    assert_eq!(
        stereovo::Params::from_file(&defaults).unwrap(),
        stereovo::Params::default()
    );
    // `params --out` never writes through a symbolic link.
    #[cfg(unix)]
    {
        let victim = dir.join("victim.txt");
        std::fs::write(&victim, "keep").unwrap();
        let link = dir.join("link.toml");
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        let code = main_with_args(args(&[
            "stereovo",
            "params",
            "--out",
            link.to_str().unwrap(),
        ]));
        assert_eq!(code, 1);
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    }
    let (a, b) = (dir.join("a.txt"), dir.join("b.txt"));
    let log = dir.join("a.jsonl");
    assert_eq!(run(&dir, &a, &["--log", log.to_str().unwrap()]), 0);
    // JSON Lines: every measured frame names its failure kind (null when ok).
    let lines: Vec<String> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    assert!(lines.len() > 2 && lines[1..].iter().all(|l| l.contains("\"failure\": ")));
    assert_eq!(run(&dir, &b, &["--params", defaults.to_str().unwrap()]), 0);
    let text = |p: &Path| std::fs::read_to_string(p).unwrap();
    assert_eq!(text(&a), text(&b), "the defaults' file must change nothing");

    // A file that cripples the disparity search, then the flag that restores the value the
    // defaults derive for this rig: the flag wins, and the run is the default one again.
    let rig = stereovo::io::calib::load_rig(&dir.join("rig.toml"), None, None).unwrap();
    let vo = stereovo::StereoOdometry::new(&rig, &stereovo::Params::default()).unwrap();
    let derived = vo.params().stereo.max_disparity.unwrap().to_string();
    let narrow = dir.join("narrow.toml");
    std::fs::write(&narrow, "[stereo]\nmax_disparity = 6\n").unwrap();
    let (c, d) = (dir.join("c.txt"), dir.join("d.txt"));
    let narrow_s = narrow.to_str().unwrap();
    assert_eq!(run(&dir, &c, &["--params", narrow_s]), 0);
    assert_ne!(text(&a), text(&c), "the file must be applied");
    assert_eq!(
        run(
            &dir,
            &d,
            &["--params", narrow_s, "--max-disparity", &derived]
        ),
        0
    );
    assert_eq!(text(&a), text(&d), "a flag overrides the file");

    // A typo in the file is an error (exit 1), before any frame is run.
    let typo = dir.join("typo.toml");
    std::fs::write(&typo, "[stereo]\nmax_disparty = 6\n").unwrap();
    assert_eq!(
        run(
            &dir,
            &dir.join("e.txt"),
            &["--params", typo.to_str().unwrap()]
        ),
        1
    );
    assert!(!dir.join("e.txt").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_associates_tum_files_by_timestamp() {
    // A ground truth at 10 Hz in a world frame (starting 5 m along x), an estimate in camera
    // 0's frame stamped 3 ms late that misses two frames: associated by time and re-based on
    // the first match, the estimate is exact.
    let dir = tmpdir("assoc");
    let at = |x0: f64, i: usize| {
        stereovo::Pose(iso_from_rt(
            &Matrix3::identity(),
            &Vector3::new(x0, 0.0, i as f64),
        ))
    };
    let gt: Vec<_> = (0..10).map(|i| at(5.0, i)).collect();
    let keep: Vec<usize> = (0..10).filter(|i| *i != 3 && *i != 7).collect();
    let est: Vec<_> = keep.iter().map(|&i| at(0.0, i)).collect();
    let gt_t: Vec<f64> = (0..10).map(|i| 100.0 + 0.1 * i as f64).collect();
    let est_t: Vec<f64> = keep.iter().map(|&i| 100.003 + 0.1 * i as f64).collect();
    let (g, e) = (dir.join("gt.tum"), dir.join("est.tum"));
    save_trajectory(&g, &gt, TrajectoryFormat::Tum, Some(&gt_t)).unwrap();
    save_trajectory(&e, &est, TrajectoryFormat::Tum, Some(&est_t)).unwrap();
    let eval = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_stereovo"))
            .args(["eval", "--gt"])
            .arg(&g)
            .arg("--est")
            .arg(&e)
            .args(extra)
            .output()
            .unwrap()
    };
    let out = eval(&[]);
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert!(text.contains("associated 8 poses by timestamp"), "{text}");
    let drift: f64 = text
        .lines()
        .find(|l| l.contains("final drift"))
        .and_then(|l| l.split_whitespace().find_map(|w| w.parse().ok()))
        .unwrap();
    assert!(drift < 1e-6, "{text}");
    // Stricter than the 3 ms offset: nothing associates, an error that says why.
    let out = eval(&["--max-diff", "0.001"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("same clock"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// What a run writes never lands on an input, another output, a folder or a symbolic link's
/// target; --resume continues only its own partial; an error mid-run keeps the poses so far.
#[test]
fn outputs_never_overwrite_inputs_and_resume_checks_what_it_resumes() {
    let dir = tmpdir("safe");
    recording(&dir);
    let rig = dir.join("rig.toml");
    let rig_text = std::fs::read(&rig).unwrap();
    let image = dir.join("left/000003.png");
    let image_bytes = std::fs::read(&image).unwrap();
    let s = |p: &Path| p.display().to_string();
    // The calibration, an image, or the same file twice: refused before anything is written.
    let out = dir.join("est.txt");
    for extra in [
        vec!["--log".to_string(), s(&rig)],
        vec!["--log".to_string(), s(&out)],
        vec!["--log".to_string(), s(&dir.join(".").join("rig.toml"))],
    ] {
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        assert_eq!(run(&dir, &out, &extra), 1, "{extra:?}");
    }
    assert_eq!(run(&dir, &image, &[]), 1, "--out on an image");
    let params = dir.join("p.toml");
    std::fs::write(&params, "threads = 1\n").unwrap();
    assert_eq!(
        run(&dir, &params, &["--params", &s(&params)]),
        1,
        "--out on the params"
    );
    assert_eq!(std::fs::read(&rig).unwrap(), rig_text);
    assert_eq!(std::fs::read(&image).unwrap(), image_bytes);
    assert_eq!(std::fs::read_to_string(&params).unwrap(), "threads = 1\n");
    assert!(!out.exists() && !dir.join("est.txt.partial").exists());

    // An existing folder as --out: refused at once, nothing left behind.
    let folder = dir.join("outdir");
    std::fs::create_dir(&folder).unwrap();
    assert_eq!(run(&dir, &folder, &[]), 1);
    assert!(!dir.join("outdir.partial").exists());

    // A symbolic link planted where the partial goes: not followed.
    #[cfg(unix)]
    {
        let victim = dir.join("important.txt");
        std::fs::write(&victim, "keep me").unwrap();
        std::os::unix::fs::symlink(&victim, dir.join("linked.txt.partial")).unwrap();
        assert_eq!(run(&dir, &dir.join("linked.txt"), &[]), 1);
        assert_eq!(run(&dir, &dir.join("linked.txt"), &["--resume"]), 1);
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep me");
    }

    // A partial of another run: other frames, another format, no record: not resumed.
    let a = dir.join("a.txt");
    let stop_after = |n: usize| {
        let asked = std::cell::Cell::new(0);
        move || {
            asked.set(asked.get() + 1);
            asked.get() > n
        }
    };
    assert_eq!(
        main_with_interrupt(run_args(&dir, &a, &[]), &stop_after(3)),
        130
    );
    let a_partial = dir.join("a.txt.partial");
    let before = std::fs::read(&a_partial).unwrap();
    assert_eq!(
        run(&dir, &a, &["--resume", "--max-frames", "5"]),
        1,
        "other frame count"
    );
    assert_eq!(
        run(&dir, &a, &["--resume", "--format", "tum"]),
        1,
        "other format"
    );
    assert_eq!(
        run(&dir, &a, &["--resume", "--seed", "7"]),
        1,
        "other parameters"
    );
    assert_eq!(
        run(&dir, &a, &[]),
        1,
        "a partial is not overwritten without --resume"
    );
    assert_eq!(std::fs::read(&a_partial).unwrap(), before);
    let b = dir.join("b.txt");
    std::fs::copy(&a_partial, dir.join("b.txt.partial")).unwrap();
    assert_eq!(
        run(&dir, &b, &["--resume"]),
        1,
        "a partial without its record"
    );

    // A last line cut by the interruption: dropped, and that frame run again.
    let cut = before.len() - 20;
    std::fs::write(&a_partial, &before[..cut]).unwrap();
    assert_eq!(run(&dir, &a, &["--resume"]), 0);
    let text = std::fs::read_to_string(&a).unwrap();
    assert_eq!(text.lines().count(), 8);
    assert!(
        text.lines().all(|l| l.split_whitespace().count() == 12),
        "whole lines only"
    );

    // An image of another size mid-run: an error, and the poses before it are kept.
    let small = stereovo::GrayImage::from_vec(vec![128; 320 * 240], 320, 240).unwrap();
    save_gray(&small, &dir.join("left/000005.png")).unwrap();
    save_gray(&small, &dir.join("right/000005.png")).unwrap();
    let c = dir.join("c.txt");
    assert_eq!(run(&dir, &c, &["--on-bad-image", "stop"]), 1);
    let (kept, _) = load_trajectory(&dir.join("c.txt.partial")).unwrap();
    assert_eq!(kept.len(), 5, "frames 0-4, the window's included");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Ctrl-C on the binary: it stops within a frame, keeps its partial, says how to resume and
/// exits 130; the same command with --resume completes the run.
#[cfg(unix)]
#[test]
fn sigint_stops_the_binary_and_resume_completes_it() {
    let dir = tmpdir("sigint");
    recording(&dir);
    // Slow frames (every refinement runs its 1000 iterations), so the signal lands mid-run.
    let params = dir.join("slow.toml");
    std::fs::write(
        &params,
        "threads = 1\n[lk]\nmax_iterations = 1000\nepsilon = 0.0\n",
    )
    .unwrap();
    let out = dir.join("est.txt");
    let mut args = run_args(&dir, &out, &["--params", params.to_str().unwrap()]);
    args.remove(0);
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_stereovo"))
        .args(&args)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let partial = dir.join("est.txt.partial");
    let t0 = std::time::Instant::now();
    while !partial.exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: kill(2) on the child's pid, which has not been waited for.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let done = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{err}");
    assert!(err.contains("--resume"), "{err}");
    assert!(!out.exists());
    assert_eq!(
        run(
            &dir,
            &out,
            &["--resume", "--params", params.to_str().unwrap()]
        ),
        0
    );
    assert_eq!(load_trajectory(&out).unwrap().0.len(), 8);
    let _ = std::fs::remove_dir_all(&dir);
}
