//! `estimate_pose` on arbitrary small images and calibrations, and `StereoOdometry` on a short
//! sequence of one fuzzed texture shifted between the eyes and between frames (so that frames
//! after the second go through feature tracking): a status or an error, never a panic, and
//! never a non-finite pose.
#![no_main]
use libfuzzer_sys::fuzz_target;
use nalgebra::Matrix3;

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 {
        return;
    }
    let w = 8 + (data[0] as usize % 57);
    let h = 8 + (data[1] as usize % 41);
    let f = 5.0 + data[2] as f64;
    let b = (data[3] as f64 - 20.0) / 10.0;
    let seed = &data[8..];
    let img = |k: usize| -> stereovo::GrayImage {
        let v: Vec<u8> = (0..w * h).map(|i| if seed.is_empty() { 0 } else { seed[(i * 7 + k * 13) % seed.len()].wrapping_mul((i % 251) as u8 ^ data[4 + k]) }).collect();
        stereovo::GrayImage::from_vec(v, w, h).expect("size matches")
    };
    let k = Matrix3::new(f, 0.0, w as f64 / 2.0, 0.0, f, h as f64 / 2.0, 0.0, 0.0, 1.0);
    let Ok(rig) = stereovo::StereoRig::rectified(&k, b, w, h) else { return };
    let (a, bb, c, d) = (img(0), img(1), img(2), img(3));
    let mut p = stereovo::Params::default();
    p.stereo.max_disparity = Some(1 + (data[5] as usize % 64));
    p.threads = 1;
    if let Ok(est) = stereovo::estimate_pose(&a.view().unwrap(), &bb.view().unwrap(), &c.view().unwrap(), &d.view().unwrap(), &rig, &p) {
        assert!(est.motion.0.to_homogeneous().iter().all(|v| v.is_finite()), "non-finite pose");
    }
    // A sequence: frame i sees the texture shifted by i·dx, the right eye by a further disparity.
    let (dx, disp) = (data[6] as usize % 5, 1 + data[7] as usize % 9);
    let texture = img(0);
    let shifted = |off: usize| -> stereovo::GrayImage {
        let t = texture.as_slice();
        let v: Vec<u8> = (0..w * h).map(|i| t[(i / w) * w + (i % w + off) % w]).collect();
        stereovo::GrayImage::from_vec(v, w, h).expect("size matches")
    };
    let Ok(mut vo) = stereovo::StereoOdometry::new(&rig, &p) else { return };
    for i in 0..4 {
        let (l, r) = (shifted(i * dx), shifted(i * dx + disp)); // disparity = disp > 0
        let _ = vo.process(&l.view().unwrap(), &r.view().unwrap());
    }
    for pose in vo.trajectory() {
        assert!(pose.0.to_homogeneous().iter().all(|v| v.is_finite()), "non-finite trajectory");
    }
});
