//! Runs `StereoOdometry::process` over a sequence and prints the median time per frame: the
//! target to run under a profiler (`valgrind --tool=callgrind`, these VMs have no hardware
//! counters) or to compare thread counts.
//!
//! `cargo run --release --example profile_frames -- [paper|car|handheld|wide|demo|kitti|DIR]
//! [--frames N] [--replays N] [--per-frame] [--threads N] [--save DIR]`. The rendered rigs are those of
//! `stereovo::synth::scenarios`; `kitti` reads the subset from `$STEREOVO_KITTI_DIR` or
//! ../shared/data/...; `--save DIR` writes the pairs and `rig.toml` to DIR, which can then be
//! given instead of a name (so that a profiler does not also time the renderer).

use std::time::Instant;

use stereovo::base::image::load_gray;
use stereovo::{io::calib::load_rig, GrayImage, Params, StereoOdometry, StereoRig};

mod common;

fn frames(name: &str, n: usize) -> stereovo::Result<(StereoRig, Vec<(GrayImage, GrayImage)>)> {
    let dir = std::path::Path::new(name);
    if name == "kitti" || dir.join("rig.toml").exists() {
        let d = if name == "kitti" {
            std::env::var("STEREOVO_KITTI_DIR")
                .unwrap_or_else(|_| "../shared/data/kitti_odometry/KITTI_sequence_1".into())
        } else {
            name.to_string()
        };
        let d = std::path::Path::new(&d);
        let first = load_gray(&d.join("image_l/000000.png"))?;
        let calib = if name == "kitti" {
            "calib.txt"
        } else {
            "rig.toml"
        };
        let rig = load_rig(&d.join(calib), None, Some((first.width(), first.height())))?;
        let mut v = Vec::new();
        for i in 0..n {
            let l = d.join(format!("image_l/{i:06}.png"));
            if !l.exists() {
                break;
            }
            v.push((
                load_gray(&l)?,
                load_gray(&d.join(format!("image_r/{i:06}.png")))?,
            ));
        }
        return Ok((rig, v));
    }
    let seq = match name {
        "car" => stereovo::synth::scenarios::car(n),
        "handheld" => stereovo::synth::scenarios::handheld(n),
        "wide" => stereovo::synth::scenarios::wide_baseline(n),
        "demo" => stereovo::synth::demo_sequence(n),
        _ => stereovo::synth::scenarios::paper_rover(n),
    };
    Ok((seq.rig, seq.left.into_iter().zip(seq.right).collect()))
}

fn main() -> stereovo::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |name: &str| common::parsed::<usize>(&args, name);
    let name = args.first().map_or("paper", String::as_str);
    let (rig, pairs) = frames(name, value("--frames").unwrap_or(12))?;
    if let Some(i) = args.iter().position(|a| a == "--save") {
        let d = std::path::PathBuf::from(args.get(i + 1).map_or("frames", String::as_str));
        for side in ["image_l", "image_r"] {
            std::fs::create_dir_all(d.join(side))
                .map_err(|e| stereovo::Error::InvalidInput(e.to_string()))?;
        }
        for (k, (l, r)) in pairs.iter().enumerate() {
            stereovo::base::image::save_gray(l, &d.join(format!("image_l/{k:06}.png")))?;
            stereovo::base::image::save_gray(r, &d.join(format!("image_r/{k:06}.png")))?;
        }
        std::fs::write(d.join("rig.toml"), stereovo::io::calib::rig_to_toml(&rig))
            .map_err(|e| stereovo::Error::InvalidInput(e.to_string()))?;
    }
    let mut params = Params::default();
    params.threads = value("--threads").unwrap_or(1);
    let mut vo = StereoOdometry::new(&rig, &params)?;
    let mut ms = Vec::new();
    // `--replays N` runs the sequence N times with a reset between, as the criterion bench
    // does: the run's one-time checks of its first pair fall in the first replay only.
    // `--per-frame` prints each frame's median over the replays after the first (frame 0 is
    // the re-initialisation, frame 1 has no velocity prior).
    for k in 0..value("--replays").unwrap_or(1).max(1) {
        if k > 0 {
            vo.reset();
        }
        for (l, r) in &pairs {
            let t = Instant::now();
            vo.process(&l.view()?, &r.view()?)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    if args.iter().any(|a| a == "--per-frame") {
        let n = pairs.len();
        let reps = ms.len() / n;
        let per: Vec<String> = (0..n)
            .map(|i| {
                let mut v: Vec<f64> = (reps.min(2) - 1..reps).map(|k| ms[k * n + i]).collect();
                v.sort_by(f64::total_cmp);
                format!("{:.2}", v.get(v.len() / 2).copied().unwrap_or(f64::NAN))
            })
            .collect();
        let over = if reps > 1 {
            "replays 2.."
        } else {
            "the one replay"
        };
        println!("frame medians over {over}: {}", per.join(" "));
    }
    let first = ms.first().copied().unwrap_or(f64::NAN);
    let mut rest = ms[1.min(ms.len())..].to_vec();
    rest.sort_by(f64::total_cmp);
    let median = rest.get(rest.len() / 2).copied().unwrap_or(f64::NAN);
    let ok = vo.statuses().iter().filter(|s| s.as_str() == "ok").count();
    println!(
        "{name}: {} frames, {ok} ok, first {first:.1} ms, median of the rest {median:.2} ms/frame, threads {}",
        ms.len(),
        params.threads
    );
    Ok(())
}
