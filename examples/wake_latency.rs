//! What a hand-over between threads costs on this machine: rayon's `join` of two busy waits
//! of known length, after the pool has been idle for 200 µs (its threads park after about 32
//! idle rounds), minus the longer wait. On the 2-core virtual machines the project runs on this
//! is about 90 µs a join: the reason the pipeline has its own spinning pool (`src/base/par.rs`).
//!
//! `cargo run --release --example wake_latency`

use std::time::{Duration, Instant};

fn spin(d: Duration) {
    let t = Instant::now();
    while t.elapsed() < d {
        std::hint::spin_loop();
    }
}

/// Median, 10th and 90th percentile of the extra time of 200 joins (µs).
fn extra(mut join: impl FnMut(Duration, Duration), a: u64, b: u64) -> [f64; 3] {
    let mut ex: Vec<f64> = (0..200)
        .map(|_| {
            let t = Instant::now();
            join(Duration::from_micros(a), Duration::from_micros(b));
            let e = t.elapsed().as_secs_f64() * 1e6 - a.max(b) as f64;
            spin(Duration::from_micros(200));
            e
        })
        .collect();
    ex.sort_by(f64::total_cmp);
    [ex[100], ex[20], ex[180]]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build()?;
    println!("rayon join, 2 threads: extra time per join (median, p10, p90), microseconds");
    for (a, b) in [(50, 500), (500, 50), (10, 100), (300, 300)] {
        let [m, lo, hi] = extra(
            |da, db| {
                pool.install(|| rayon::join(|| spin(da), || spin(db)));
            },
            a,
            b,
        );
        println!("  from outside the pool, halves {a} and {b} us: {m:.1} ({lo:.1}, {hi:.1})");
    }
    pool.install(|| {
        for (a, b) in [(50, 500), (500, 50)] {
            let [m, lo, hi] = extra(
                |da, db| {
                    rayon::join(|| spin(da), || spin(db));
                },
                a,
                b,
            );
            println!("  inside the pool, halves {a} and {b} us: {m:.1} ({lo:.1}, {hi:.1})");
        }
    });
    Ok(())
}
