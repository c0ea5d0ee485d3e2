#!/usr/bin/env bash
# Runs every test: the Rust suite, then the Python package built as a wheel, installed into a
# fresh virtual environment (with only numpy + test tools) and tested with pytest, and the
# .pyi stubs checked against the compiled module with mypy.stubtest.
set -euo pipefail
cd "$(dirname "$0")/.."

# The floors of the crate: no import up a floor, no circle (and the check's own self-test).
python3 scripts/check_layers.py
python3 scripts/check_layers.py --self-test >/dev/null
# The core builds without the renderer, the CLI and the bag readers.
cargo check --release --lib --no-default-features --quiet 2>&1

cargo test --release --all-targets 2>&1
echo "note: an 'error: unrecognized subcommand' line above is expected (tests/cli.rs feeds the CLI bad arguments)"
# The examples in the API docs (--all-targets leaves doctests out), and the docs themselves:
# every public item documented, warnings as errors.
cargo test --release --doc 2>&1
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --quiet 2>&1
# Lints, warnings as errors (the Python bindings included), where clippy is installed.
if cargo clippy --version >/dev/null 2>&1; then
  cargo clippy --release --all-targets --features python --quiet -- -D warnings 2>&1
else
  echo "note: cargo clippy not installed; lints skipped"
fi

VENV="${STEREOVO_TEST_VENV:-target/test-venv}"
python3 -m venv "$VENV"
VENV="$(cd "$VENV" && pwd)"
"$VENV/bin/pip" install --quiet --upgrade pip
"$VENV/bin/pip" install --quiet "maturin>=1.7,<2" ziglang auditwheel numpy pytest mypy pyyaml evo rosbags
# The wheel a release ships: linked against glibc 2.17 through zig (manylinux2014, so that pip
# takes it on Ubuntu 20.04, Debian 11 and RHEL 8), symbols stripped; auditwheel confirms the tag.
rm -rf target/wheels
PATH="$VENV/bin:$PATH" "$VENV/bin/maturin" build --release --quiet --zig --compatibility manylinux2014 --out target/wheels 2>&1
"$VENV/bin/auditwheel" show target/wheels/*.whl | tee target/auditwheel.txt
grep -q 'manylinux_2_17_x86_64' target/auditwheel.txt || { echo "the wheel is not manylinux_2_17"; exit 1; }
ls -l target/wheels/*.whl | awk '{printf "wheel: %s, %.1f MB\n", $NF, $5 / 1e6}'
"$VENV/bin/pip" install --quiet --force-reinstall --no-deps target/wheels/*.whl
# The [ros2] extra (rclpy and the ROS 2 messages, from PyPI) for tests/python/test_ros2.py and
# the [ray] extra for tests/python/test_batch.py; both run their scenarios in a network
# namespace of their own (unshare -n; root, as in CI).
WHEEL="$(ls target/wheels/*.whl)"
"$VENV/bin/pip" install --quiet "${WHEEL}[ros2,ray]"
# Run from tests/python so the installed wheel (not the source tree) is imported.
(cd tests/python && "$VENV/bin/python" -m pytest -q -rs . )
python3 scripts/gen_api_docs.py --check
(cd tests/python && "$VENV/bin/python" -m mypy.stubtest stereovo_rs._stereovo_rs --allowlist ../../python/stubtest-allowlist.txt)
"$VENV/bin/stereovo" --version

# The wheel alone in a fresh venv: pip must pull in numpy and nothing else, and the installed
# `stereovo` command must run the embedded demo.
WVENV="$(dirname "$VENV")/wheel-only-venv"
rm -rf "$WVENV"
python3 -m venv "$WVENV"
"$WVENV/bin/pip" install --quiet target/wheels/*.whl
extra="$("$WVENV/bin/pip" list --format=freeze | grep -viE '^(numpy|stereovo-rs|stereovo_rs|pip|setuptools)==' || true)"
if [ -n "$extra" ]; then echo "wheel pulled in unexpected packages: $extra"; exit 1; fi
"$WVENV/bin/stereovo" demo --frames 3 | tail -3
(cd /tmp && "$WVENV/bin/python" -c "import stereovo_rs as s; print('wheel-only import ok:', s.Params().stereo.max_disparity)")

# The sdist: everything the build needs and none of the test data; pip builds it from source
# in a fresh venv and the demo runs.
rm -rf target/sdist
"$VENV/bin/maturin" sdist --out target/sdist 2>&1 | tail -1
SDIST="$(ls target/sdist/*.tar.gz)"
tar tzf "$SDIST" > target/sdist/contents.txt
for f in Cargo.toml Cargo.lock pyproject.toml README.md LICENSE-MIT LICENSE-APACHE src/lib.rs src/python/mod.rs python/stereovo_rs/__init__.py python/stereovo_rs/_stereovo_rs.pyi; do
  grep -q "/$f\$" target/sdist/contents.txt || { echo "sdist lacks $f"; exit 1; }
done
if grep -qE '/tests/|\.png$|/shared/' target/sdist/contents.txt; then echo "sdist carries test files or data"; exit 1; fi
echo "sdist: $SDIST, $(wc -l < target/sdist/contents.txt) files, $(du -k "$SDIST" | cut -f1) kB"
SVENV="$(dirname "$VENV")/sdist-venv"
rm -rf "$SVENV"
python3 -m venv "$SVENV"
"$SVENV/bin/pip" install --quiet "$SDIST"
"$SVENV/bin/stereovo" demo --frames 3 | tail -2

# The crate as crates.io would get it: packaged (the file list checked by cargo), then built on
# its own from the package, with its default features and without them.
cargo package --no-verify --allow-dirty --quiet 2>&1
PKG="target/package/stereovo-$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)"
rm -rf "$PKG" && tar xzf "$PKG.crate" -C target/package
# The list in a file: `tar | grep -q` would end tar early, and pipefail would call that a miss.
tar tzf "$PKG.crate" > "$PKG.contents.txt"
echo "crate: $PKG.crate, $(wc -l < "$PKG.contents.txt") files, $(du -k "$PKG.crate" | cut -f1) kB"
for f in LICENSE-MIT LICENSE-APACHE; do
  grep -q "/$f\$" "$PKG.contents.txt" || { echo "the crate lacks $f"; exit 1; }
done
CARGO_TARGET_DIR="$PWD/target" cargo build --release --quiet --manifest-path "$PKG/Cargo.toml" 2>&1
CARGO_TARGET_DIR="$PWD/target" cargo build --release --quiet --lib --no-default-features --manifest-path "$PKG/Cargo.toml" 2>&1
echo "the packaged crate builds (default features and none)"

# What did not run, and why (pytest's own skips are listed above by -rs).
KITTI="${STEREOVO_KITTI_DIR:-../shared/data/kitti_odometry/KITTI_sequence_1}"
if [ -f "$KITTI/calib.txt" ]; then
  echo "KITTI data found at $KITTI: its tests ran"
else
  echo "skipped: the KITTI tests (tests/kitti.rs, tests/python/test_kitti.py, test_evo.py, test_readme.py): no data at $KITTI; set STEREOVO_KITTI_DIR"
fi
EUROC="${STEREOVO_EUROC_CALIB_DIR:-$KITTI/../../euroc_calib}"
[ -f "$EUROC/cam0_sensor.yaml" ] || EUROC=../shared/data/euroc_calib
if [ -f "$EUROC/cam0_sensor.yaml" ]; then
  echo "EuRoC calibration found at $EUROC: tests/recordings.rs parsed it"
else
  echo "skipped: tests/recordings.rs euroc_sensor_yaml_parses_to_its_documented_values: no EuRoC calibration; set STEREOVO_EUROC_CALIB_DIR"
fi
MH01="${STEREOVO_EUROC_HANDHELD_DIR:-../shared/data/euroc_mh01_handheld}"
if [ -f "$MH01/poses_cam0_kitti.txt" ]; then
  echo "EuRoC MH_01 hand-held slice found at $MH01: tests/euroc_handheld.rs ran"
else
  echo "skipped: tests/euroc_handheld.rs: no EuRoC MH_01 slice at $MH01; set STEREOVO_EUROC_HANDHELD_DIR"
fi
