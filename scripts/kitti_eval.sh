#!/usr/bin/env bash
# Runs stereovo over the KITTI subset with the full pipeline, without the sliding window, without
# feature tracking, and with the paper's pure QUEST, and prints the evaluation of each (final drift, per-frame rotation
# error, ATE...), so the gain of each stage is visible.
# Usage: scripts/kitti_eval.sh [KITTI_DIR]   (default: $STEREOVO_KITTI_DIR or ../shared/data/...)
set -euo pipefail
cd "$(dirname "$0")/.."
K="${1:-${STEREOVO_KITTI_DIR:-../shared/data/kitti_odometry/KITTI_sequence_1}}"
cargo build --release --quiet
OUT="${TMPDIR:-/tmp}/stereovo-kitti-eval"
mkdir -p "$OUT"
for mode in full no-window no-track pure-quest; do
  flag=""
  [ "$mode" = no-window ] && flag="--no-window"
  [ "$mode" = no-track ] && flag="--no-track"
  [ "$mode" = pure-quest ] && flag="--pure-quest"
  echo "== $mode"
  ./target/release/stereovo run --calib "$K/calib.txt" --left "$K/image_l" --right "$K/image_r" \
      --out "$OUT/$mode.txt" --log "$OUT/$mode.csv" --quiet $flag
  ./target/release/stereovo eval --gt "$K/poses.txt" --est "$OUT/$mode.txt"
done
# The ground truth's frames 1-12 are interpolated (see scripts/kitti_crosscheck.py): the
# default run from frame 12 on, re-based there.
echo "== full, frames 12-50"
./target/release/stereovo eval --gt "$K/poses.txt" --est "$OUT/full.txt" --from 12
echo "== no-window, frames 12-50"
./target/release/stereovo eval --gt "$K/poses.txt" --est "$OUT/no-window.txt" --from 12
