//! Prints every pose the pipeline computes on the project's reference inputs, bit for bit
//! (the f64 bits in hex, beside a readable value), so that a refactoring can show it changed
//! no arithmetic: run it before and after and `diff` the two outputs.
//!
//! Inputs: the paper's four cases (`estimate_pose`, `Params::paper_rig()`), the demo
//! sequence, the four rendered rigs of `stereovo::synth::scenarios` with the defaults, and the
//! KITTI subset when it is present (`$STEREOVO_KITTI_DIR` or ../shared/data/...).
//!
//! `cargo run --release --example fingerprint [-- --threads N] > before.txt` (the default uses
//! every core; the output must not depend on N either).

use nalgebra::Isometry3;
use stereovo::base::image::load_gray;
use stereovo::synth::{paper_cases, paper_mounts, paper_rig, paper_scene, render_sequence};
use stereovo::{estimate_pose, io::calib::load_rig, Params, Pose, StereoOdometry, StereoRig};

fn print_pose(label: &str, m: &nalgebra::Matrix4<f64>) {
    // The 3x4 top rows, row-major.
    let bits: Vec<String> = (0..3)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| format!("{:016x}", m[(r, c)].to_bits()))
        .collect();
    println!(
        "{label} t=({:.9} {:.9} {:.9}) {}",
        m[(0, 3)],
        m[(1, 3)],
        m[(2, 3)],
        bits.join("")
    );
}

fn run(
    label: &str,
    rig: &StereoRig,
    frames: impl Iterator<Item = (stereovo::GrayImage, stereovo::GrayImage)>,
) -> stereovo::Result<()> {
    let mut params = Params::default();
    params.threads = threads();
    params.window.size = arg("--window").unwrap_or(0);
    let mut vo = StereoOdometry::new(rig, &params)?;
    for (l, r) in frames {
        vo.process(&l.view()?, &r.view()?)?;
    }
    let traj: &[Pose] = vo.trajectory();
    for (i, (p, s)) in traj.iter().zip(vo.statuses()).enumerate() {
        print_pose(&format!("{label} {i:3} {s}"), &p.matrix());
    }
    Ok(())
}

fn threads() -> usize {
    arg("--threads").unwrap_or(0)
}

/// The number after `flag` on the command line.
fn arg(flag: &str) -> Option<usize> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
}

fn main() -> stereovo::Result<()> {
    let rig = paper_rig();
    let (t_rover_left, _) = paper_mounts();
    let mut paper_params = Params::paper_rig();
    paper_params.threads = threads();
    for (name, m) in paper_cases() {
        let seq = render_sequence(
            &paper_scene(),
            &rig,
            &t_rover_left,
            &[Isometry3::identity(), m],
            &Default::default(),
        );
        let est = estimate_pose(
            &seq.left[0].view()?,
            &seq.right[0].view()?,
            &seq.left[1].view()?,
            &seq.right[1].view()?,
            &rig,
            &paper_params,
        )?;
        print_pose(
            &format!("paper case {name}: {}", est.status),
            &est.pose().matrix(),
        );
    }
    let seqs = [
        ("demo", stereovo::synth::demo_sequence(16)),
        ("paper", stereovo::synth::scenarios::paper_rover(37)),
        ("car", stereovo::synth::scenarios::car(20)),
        ("handheld", stereovo::synth::scenarios::handheld(25)),
        ("wide", stereovo::synth::scenarios::wide_baseline(12)),
    ];
    for (name, seq) in seqs {
        let frames = seq.left.iter().cloned().zip(seq.right.iter().cloned());
        run(name, &seq.rig, frames)?;
    }
    let kitti = std::env::var("STEREOVO_KITTI_DIR")
        .unwrap_or_else(|_| "../shared/data/kitti_odometry/KITTI_sequence_1".into());
    let d = std::path::Path::new(&kitti);
    if d.join("calib.txt").exists() {
        let first = load_gray(&d.join("image_l/000000.png"))?;
        let rig = load_rig(
            &d.join("calib.txt"),
            None,
            Some((first.width(), first.height())),
        )?;
        let n = std::fs::read_dir(d.join("image_l"))
            .map(|r| r.count())
            .unwrap_or(0);
        let frames = (0..n).filter_map(|i| {
            let l = load_gray(&d.join(format!("image_l/{i:06}.png"))).ok()?;
            let r = load_gray(&d.join(format!("image_r/{i:06}.png"))).ok()?;
            Some((l, r))
        });
        run("kitti", &rig, frames)?;
    } else {
        println!("kitti: not found at {kitti}");
    }
    Ok(())
}
