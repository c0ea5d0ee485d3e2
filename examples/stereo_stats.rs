//! Diagnostic: statistics of the left-right stereo matches on one pair (vertical offset found
//! by a 2-D refinement, disparity change between 1-D and 2-D refinement).
//! Usage: cargo run --release --example stereo_stats -- LEFT.png RIGHT.png
use stereovo::base::image::load_gray;
use stereovo::features::harris::{HarrisDetector, HarrisParams};
use stereovo::features::lk::{LkParams, LkRefiner};
use stereovo::features::ncc::{StereoMatcher, StereoParams};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let l = load_gray(std::path::Path::new(&a[1])).expect("left");
    let r = load_gray(std::path::Path::new(&a[2])).expect("right");
    let (lv, rv) = (l.view().unwrap(), r.view().unwrap());
    let corners = HarrisDetector::new(HarrisParams::default())
        .unwrap()
        .detect(&lv);
    let mut m = StereoMatcher::new(StereoParams::default()).unwrap();
    m.set_images(&lv, &rv);
    let mut lk = LkRefiner::new(LkParams::default());
    let (mut dys, mut dds) = (vec![], vec![]);
    for c in &corners {
        let (x, y) = (c.ix as usize, c.iy as usize);
        let Some(mm) = m.match_point(x, y) else {
            continue;
        };
        let xr = x as f32 - mm.disparity;
        let (Some(h), Some(f)) = (
            lk.refine(&lv, x as f32, y as f32, &rv, xr, y as f32, true),
            lk.refine(&lv, x as f32, y as f32, &rv, xr, y as f32, false),
        ) else {
            continue;
        };
        dys.push(f.y - y as f32);
        dds.push(f.x - h.x);
    }
    let n = dys.len() as f32;
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    let sd = |v: &[f32]| {
        let m = mean(v);
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / v.len() as f32).sqrt()
    };
    let mut sorted = dys.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    println!("{n} matches: vertical offset mean {:.4} median {:.4} sd {:.4}; x(2D) - x(1D) mean {:.4} sd {:.4}", mean(&dys), sorted[sorted.len() / 2], sd(&dys), mean(&dds), sd(&dds));
}
