//! The presets in `configs/` are the Rust presets, and `stereovo params` output reads back.

use std::path::Path;
use stereovo::Params;

fn config(name: &str) -> Params {
    Params::from_file(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("configs")
            .join(name),
    )
    .unwrap()
}

#[test]
fn config_files_equal_the_rust_presets() {
    assert_eq!(config("paper_rig.toml"), Params::paper_rig());
    assert_eq!(config("paper_quest.toml"), Params::paper_quest());
    assert_ne!(Params::paper_rig(), Params::default());
}

#[test]
fn every_config_file_parses() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            Params::from_file(&p).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 2);
}
