#!/usr/bin/env bash
# Fuzzes every target of fuzz/ (or those named) for SECONDS each with libFuzzer; see FUZZING.md.
#
#   scripts/fuzz.sh SECONDS [TARGET...]     # SECONDS = 0: build and write the seeds only
#
# Stable toolchain, no cargo-fuzz: the targets link libFuzzer through libfuzzer-sys and only the
# workspace's crates are compiled with coverage instrumentation (scripts/fuzz-rustc.sh as
# RUSTC_WORKSPACE_WRAPPER), in the dev profile with the test build's features, so every dependency's
# artifact is the test build's and only marus's own crates compile again.
#
# Each run starts from fuzz/corpus/TARGET/ (gitignored; the seeds are rewritten every time: small valid
# inputs from data/plus/, docs/, the README and the targets' own writers) and grows it. A crash, a
# timeout or an out-of-memory exits non-zero after printing the artifact (fuzz/artifacts/TARGET/) and
# the command that replays it.
set -euo pipefail
cd "$(dirname "$0")/.."

ALL=(metafile nrrd plus_config igtl_message scenario system_config study_file plan_input register_input calibrate_input)
usage() { echo "usage: scripts/fuzz.sh SECONDS [TARGET...]  (targets: ${ALL[*]})" >&2; exit 2; }
[ $# -ge 1 ] && [[ $1 =~ ^[0-9]+$ ]] || usage
seconds=$1
shift
targets=("$@")
((${#targets[@]})) || targets=("${ALL[@]}")
for t in "${targets[@]}"; do
  [[ " ${ALL[*]} " == *" $t "* ]] || { echo "fuzz.sh: unknown target '$t'" >&2; usage; }
done

# libfuzzer-sys compiles libFuzzer's C++ with the cc crate, which asks for `c++` unless CXX is set.
if [ -z "${CXX:-}" ] && ! command -v c++ >/dev/null; then
  if command -v g++ >/dev/null; then export CXX=g++
  elif command -v clang++ >/dev/null; then export CXX=clang++
  else echo "fuzz.sh: no C++ compiler (g++ or clang++; scripts/setup.sh installs clang)" >&2; exit 1
  fi
fi

# `--workspace --all-features`, as the test build: cargo unifies the dependencies' features over the
# packages it is asked for, so building only marus-fuzz would compile much of the tree again with
# fewer features. `--bin` keeps it to the fuzz targets.
unset CLIPPY_ARGS
bins=()
for t in "${targets[@]}"; do bins+=(--bin "$t"); done
started=$(date +%s)
RUSTC_WORKSPACE_WRAPPER="$PWD/scripts/fuzz-rustc.sh" cargo build --workspace --all-features --locked "${bins[@]}"
echo "fuzz.sh: built ${#targets[@]} target(s) in $(($(date +%s) - started)) s"
out=${CARGO_TARGET_DIR:-target}/debug

seed_engine() {
  local t=$1 dir=$2
  case $t in
    metafile)
      printf 'ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\nElementSpacing = 1 1 1\nOffset = 0 0 0\nElementDataFile = LOCAL\n\x01\x02\x03\x04\x05\x06\x07\x08' >"$dir/volume.mha"
      # The first frames of the PLUS sequence (the reader refuses the cut, the fuzzer shortens DimSize).
      head -c 65536 data/plus/SpinePhantomFreehand.igs.mha >"$dir/sequence-head.mha" ;;
    nrrd)
      printf 'NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspacings: 1 1 1\nencoding: raw\n\n\x01\x02\x03\x04\x05\x06\x07\x08' >"$dir/volume.nrrd"
      printf 'NRRD0004\ntype: ushort\ndimension: 3\nsizes: 2 1 2\nspace directions: (1,0,0) (0,1,0) (0,0,2)\nspace origin: (0,0,0)\nendian: little\nencoding: raw\n\n\x01\x00\x02\x00\x03\x00\x04\x00' >"$dir/volume-space.nrrd" ;;
    plus_config)
      cp data/plus/config/*.xml "$dir/" ;;
  esac
}

write_seeds() {
  local t=$1 dir=fuzz/corpus/$1
  mkdir -p "$dir" "fuzz/artifacts/$t"
  case $t in
    metafile | nrrd | plus_config) seed_engine "$t" "$dir" ;;
    *) MARUS_FUZZ_WRITE_SEEDS=$dir "$out/$t" >/dev/null 2>&1 || { echo "fuzz.sh: $t could not write its seeds" >&2; exit 1; } ;;
  esac
  case $t in
    scenario)
      # The README's scenario example (the ```toml block under "Scenario files").
      awk '/^## Scenario files/ {s = 1} s && /^```toml/ {c = 1; next} c && /^```/ {exit} c' README.md >"$dir/readme.toml" ;;
    system_config) cp docs/SYSTEM.example.toml "$dir/SYSTEM.example.toml" ;;
    study_file) cp docs/STUDY.example.toml "$dir/STUDY.example.toml" ;;
  esac
}

failed=()
for t in "${targets[@]}"; do
  write_seeds "$t"
  ((seconds > 0)) || continue
  log=fuzz/artifacts/$t.log
  # 64 KiB inputs for the file readers (their seeds are larger than libFuzzer's default 4 KiB); a
  # single allocation over 256 MiB or a unit over 10 s is a failure, as a panic is.
  extra=()
  case $t in metafile | nrrd | plus_config) extra+=(-max_len=65536) ;; esac
  echo "==> fuzz $t for ${seconds} s (log: $log)"
  set +e
  nice -n "${FUZZ_NICE:-0}" "$out/$t" "fuzz/corpus/$t" -max_total_time="$seconds" -print_final_stats=1 \
    -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=256 -artifact_prefix="fuzz/artifacts/$t/" \
    "${extra[@]}" >"$log" 2>&1
  rc=$?
  set -e
  grep -m1 -E '^INFO: Loaded [0-9]+ modules' "$log" || true
  grep -E '^#[0-9]+' "$log" | tail -n1 || true
  grep -E '^stat::(number_of_executed_units|peak_rss_mb|new_units_added)' "$log" || true
  if ((rc != 0)); then
    tail -n 40 "$log"
    artifact=$(grep -oE 'Test unit written to \S+' "$log" | tail -n1 | cut -d' ' -f5 || true)
    echo "fuzz.sh: $t FAILED (exit $rc); artifact: ${artifact:-none}" >&2
    [ -n "$artifact" ] && echo "fuzz.sh: replay with: $out/$t $artifact   (after scripts/fuzz.sh 0 $t)" >&2
    failed+=("$t")
  fi
done
((${#failed[@]} == 0)) || { echo "fuzz.sh: failed: ${failed[*]}" >&2; exit 1; }
echo "fuzz.sh: ${#targets[@]} target(s) ran $seconds s each without a crash"
