//! A parameter file of arbitrary text: an error naming what is wrong, or parameters that are
//! in their ranges, write back to the same parameters, and resolve against a rig to pixel
//! ranges that fit its image. Never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(p) = stereovo::Params::from_toml(text) else { return };
    p.validate().expect("from_toml validates");
    let back = stereovo::Params::from_toml(&p.to_toml()).expect("to_toml reads back");
    assert_eq!(back, p, "to_toml loses nothing");
    let k = nalgebra::Matrix3::new(500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0);
    if let Ok(rig) = stereovo::StereoRig::rectified(&k, 0.1, 640, 480) {
        if let Ok(vo) = stereovo::StereoOdometry::new(&rig, &p) {
            let r = vo.params();
            assert!(r.stereo.max_disparity.is_some() && r.temporal.search_radius.is_some());
        }
    }
});
