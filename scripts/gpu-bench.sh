#!/usr/bin/env bash
# The compounding engine's GPU figures on a machine with a hardware GPU that has no Rust toolchain:
# built here, run there.
#
#   scripts/gpu-bench.sh prepare    # here: builds the bench, gathers the Vulkan loader (apt-get download)
#   scripts/gpu-bench.sh run [OUT]  # there, from the repository root, with .gpu-bench and .gl beside it
#
# `prepare` puts the stripped `compound` bench binary into .gpu-bench/ and the Vulkan loader's Debian
# packages (libvulkan1 and the GL libraries a bare machine lacks) into .gl/, both ignored by git
# (.git/info/exclude). Take both folders to the GPU machine with the working tree (data/plus is read
# there). `run` unpacks the loader, finds the NVIDIA Vulkan driver, and runs the `end_to_end` rows on
# the GPU and the CPU (upload, compounding and read-back of the 21 SpinePhantom frames, and on the
# GPU of the 2000-frame sweep), then `compound/gpu` (compounding alone), writing the adapter line and criterion's
# figures to OUT/gpu-bench.txt (OUT defaults to $OUT, else .gpu-bench/). About 4-6 minutes.
# GPU_BENCH_FILTERS (space-separated criterion filters) replaces those two groups, e.g. for a dry run
# here: GPU_BENCH_FILTERS=end_to_end/cpu/pnn/plus scripts/gpu-bench.sh run
# BENCHMARKS.md records what it printed.
set -euo pipefail
cd "$(dirname "$0")/.."

case "${1:-}" in
prepare)
  mkdir -p .gpu-bench .gl
  for ignored in /.gpu-bench/ /.gl/; do
    grep -qxF "$ignored" .git/info/exclude 2>/dev/null || echo "$ignored" >>.git/info/exclude
  done
  # The bench binary is the one `cargo bench` runs; --message-format gives its path.
  binary=$(cargo bench --locked --bench compound --no-run --message-format=json 2>/dev/null |
    python3 -c 'import json,sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "compound" and m.get("executable"):
        print(m["executable"])' | tail -1)
  [ -x "$binary" ] || { echo "gpu-bench: the compound bench did not build" >&2; exit 1; }
  strip -o .gpu-bench/compound "$binary"
  mkdir -p /tmp/amd64/partial
  apt_amd64=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64)
  apt-get "${apt_amd64[@]}" update -qq
  (cd .gl && apt-get "${apt_amd64[@]}" download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
  du -sh .gpu-bench .gl
  echo "prepared: carry .gpu-bench and .gl, run: bash scripts/gpu-bench.sh run"
  ;;
run)
  out=${2:-${OUT:-.gpu-bench}}
  mkdir -p "$out"
  [ -x .gpu-bench/compound ] || { echo "gpu-bench: run 'scripts/gpu-bench.sh prepare' here first" >&2; exit 2; }
  if ! ldconfig -p | grep -q libvulkan.so.1; then
    for f in .gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
  fi
  icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  [ -f "$icd" ] && export VK_DRIVER_FILES=$icd
  # The bench was built here and knows this machine's path to the data; there it is the working tree's.
  export MARUS_PLUS_DATA="$PWD/data/plus"
  report="$out/gpu-bench.txt"
  {
    echo "# $(date -u +%FT%TZ) $(uname -m), $(nproc) cores"
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null || true
  } >"$report"
  # Each row at most about 3 s of measurement; the long sweep's rows dominate.
  for filter in ${GPU_BENCH_FILTERS:-end_to_end/ compound/gpu/}; do
    .gpu-bench/compound --bench "$filter" --noplot 2>&1 | tee -a "$report"
  done
  echo "written $report"
  ;;
*)
  sed -n '2,17p' "$0" >&2
  exit 2
  ;;
esac
