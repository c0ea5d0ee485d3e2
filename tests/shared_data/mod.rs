//! The shared datasets the tests read (../shared/data, beside the repository; never copied
//! into it): found at `$var` or at `rel` under ../shared/data, by a `marker` file in it.
//! Absent, the test skips, except under CI=true, where absence is a failure.

use std::path::PathBuf;

/// The folder of the dataset `what`, or `None` (the test then returns) when it is absent
/// outside CI.
pub fn shared_data(var: &str, rel: &str, marker: &str, what: &str) -> Option<PathBuf> {
    let d = std::env::var(var).map(PathBuf::from).unwrap_or_else(|_| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data")
            .join(rel)
    });
    if d.join(marker).exists() {
        return Some(d);
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "{what} missing at {} (required under CI=true; set {var})",
        d.display()
    );
    eprintln!("skipping: {what} not found at {} (set {var})", d.display());
    None
}
