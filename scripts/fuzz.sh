#!/usr/bin/env bash
# Runs each cargo-fuzz target for a bounded time (default 60 s each); not part of CI's default
# path. Needs `cargo install cargo-fuzz`; on a stable toolchain RUSTC_BOOTSTRAP=1 enables the
# sanitizer flags cargo-fuzz passes. Crashes land in fuzz/artifacts/<target>/: add each as a
# regression test (tests/fuzz_regressions.rs) once fixed.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
SECS="${1:-60}"
for t in calib_parsers params_file estimate_pose; do
  echo "== $t (${SECS}s)"
  RUSTC_BOOTSTRAP=1 cargo fuzz run "$t" -- -max_total_time="$SECS" -rss_limit_mb=4096 2>&1 | grep -E "^#[0-9]+.*(DONE|pulse)|Done|ERROR|panicked|SUMMARY" | tail -3
done
