#!/usr/bin/env bash
# Runs every check of marus: formatting, clippy, the whole workspace's tests (GPU tests on lavapipe when no
# GPU is present), the optional features, and the Python binding's pytest suite.
# Installs what is missing first (scripts/setup.sh). Set MARUS_REQUIRE_GPU=1 to make a missing GPU adapter
# a failure instead of a skip (CI does).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

export CARGO_TERM_COLOR=${CARGO_TERM_COLOR:-never}
# Headless: Mesa's Vulkan device-select layer would print an XDG_RUNTIME_DIR error per wgpu instance.
[ -z "${XDG_RUNTIME_DIR:-}" ] && export NODEVICE_SELECT=${NODEVICE_SELECT:-1}
step() { printf '\n==> %s\n' "$*"; }

step "cargo fmt --check"
cargo fmt --all --check

step "cargo clippy (all targets, all features, -D warnings)"
cargo clippy --workspace --all-targets --all-features --locked -- -D warnings

step "cargo test (all features)"
cargo test --workspace --all-features --locked

step "Python binding: maturin wheel + pytest (reuses the CLI the tests above built)"
MARUS_CLI="${CARGO_TARGET_DIR:-target}/debug/marus" scripts/python-tests.sh

echo
echo "all checks passed"
