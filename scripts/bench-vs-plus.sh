#!/usr/bin/env bash
# marus against PLUS's volume reconstructor on the same cases and the same cores, run alternately;
# prints the ratio table of BENCHMARKS.md (see scripts/bench_vs_plus.py for what is measured).
#
#   scripts/bench-vs-plus.sh VRBENCH [--runs 5] [--threads 2] [--spacings 0.5 0.2] [--backend cpu|gpu]
#
# VRBENCH: PLUS/IGSIO's reconstructor as a command-line program, built by scripts/plus-baseline/build.sh
# (vtkIGSIOVolumeReconstructor, byte-identical to PLUS's regression volumes; about 10 min on 2 cores). marus is built here with
# the release profile; MARUS_BIN may name a binary instead.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 1 ] || { sed -n '2,10p' "$0" >&2; exit 2; }
vrbench=$(realpath "$1"); shift
[ -x "$vrbench" ] || { echo "bench-vs-plus: $vrbench is not an executable" >&2; exit 2; }
if [ -z "${MARUS_BIN:-}" ]; then
  cargo build --release --locked --bin marus >&2
  MARUS_BIN="${CARGO_TARGET_DIR:-target}/release/marus"
fi
exec python3 scripts/bench_vs_plus.py "$vrbench" "$MARUS_BIN" "$@"
