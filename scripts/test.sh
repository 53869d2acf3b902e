#!/usr/bin/env bash
# Runs every check of marus: formatting, clippy, the whole workspace's tests (GPU tests on lavapipe when no
# GPU is present), the optional features, the Python binding's pytest suite, and 20 s of fuzzing per
# fuzz target (scripts/fuzz.sh).
# Installs what is missing first (scripts/setup.sh). Set MARUS_REQUIRE_GPU=1 to make a missing GPU adapter
# a failure instead of a skip (CI does).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

export CARGO_TERM_COLOR=${CARGO_TERM_COLOR:-never}
# Headless: Mesa's Vulkan device-select layer would print an XDG_RUNTIME_DIR error per wgpu instance.
[ -z "${XDG_RUNTIME_DIR:-}" ] && export NODEVICE_SELECT=${NODEVICE_SELECT:-1}
step() { printf '\n==> %s\n' "$*"; }

step "cargo fmt --check; every public type name once; the documents' paths exist"
cargo fmt --all --check
python3 scripts/check-public-names.py
python3 scripts/check-doc-paths.py

# Clippy lints the workspace's crates while they are compiled for the tests: clippy-driver as the
# workspace's compiler wrapper is what `cargo clippy` itself runs, there on a `cargo check`, which would
# compile every dependency a second time (in check mode). CLIPPY_ARGS carries `-D warnings` to it, as
# `cargo clippy -- -D warnings` does.
command -v clippy-driver >/dev/null || { echo "test.sh: clippy-driver not found (rustup component add clippy)" >&2; exit 1; }
export RUSTC_WORKSPACE_WRAPPER=clippy-driver
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"

# One build of every target in one feature set: lib, bins, tests, examples, the benches (compiled, not
# run, so that every target is linted) and the Python module (python/, a cdylib). `cargo test` then
# finds all of it built. Building the Python module with maturin instead would resolve the binding's
# narrower features alone and compile most of the dependency tree a second time. The fuzz targets are
# built by scripts/fuzz.sh, instrumented.
step "cargo build --all-targets, cargo test (all features; clippy -D warnings on every target as it compiles)"
cargo build --workspace --all-features --locked --all-targets --exclude marus-fuzz
cargo test --workspace --all-features --locked
unset RUSTC_WORKSPACE_WRAPPER CLIPPY_ARGS

step "Python binding: pytest (the module and the CLI the build above made)"
out=${CARGO_TARGET_DIR:-target}/debug
MARUS_CLI="$out/marus" MARUS_PYTHON_MODULE="$out/lib_marus.so" scripts/python-tests.sh

# After the test build: the fuzz targets reuse its dependencies and compile only marus's crates again.
step "fuzz every target for 20 s (scripts/fuzz.sh; FUZZING.md)"
scripts/fuzz.sh 20

echo
echo "all checks passed"
