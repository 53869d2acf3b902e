#!/usr/bin/env bash
# RUSTC_WORKSPACE_WRAPPER of scripts/fuzz.sh: cargo runs it as `fuzz-rustc.sh rustc ARGS...` for the
# workspace's own crates only, so only they get libFuzzer's coverage instrumentation and every
# dependency keeps the artifacts of the test build (same profile, same features, same flags). cargo
# hashes the workspace wrapper into the members' artifact names, so the instrumented crates live beside
# the test build's instead of replacing them.
#
# The flags are cargo-fuzz's (its `--sanitizer none` build): inline 8-bit counters, a PC table,
# comparison tracing and stack depth for libFuzzer, and `--cfg fuzzing`. Build scripts run on this machine at build
# time, not inside the fuzzer: they are compiled as usual (instrumented, they would not link).
set -euo pipefail
rustc=$1
shift
case " $* " in
  *" --crate-name build_script_"* | *" --crate-type proc-macro "* | *" -vV "* | *" --print"*)
    exec "$rustc" "$@" ;;
esac
exec "$rustc" "$@" \
  -Cpasses=sancov-module \
  -Cllvm-args=-sanitizer-coverage-level=4 \
  -Cllvm-args=-sanitizer-coverage-inline-8bit-counters \
  -Cllvm-args=-sanitizer-coverage-pc-table \
  -Cllvm-args=-sanitizer-coverage-trace-compares \
  -Cllvm-args=-sanitizer-coverage-stack-depth \
  --cfg fuzzing --check-cfg 'cfg(fuzzing)'
