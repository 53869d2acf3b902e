#!/usr/bin/env bash
# Builds the marus Python wheel (python/, maturin) and runs its pytest suite (python/tests) against
# the installed wheel and the `marus` CLI built by cargo.
#
# - Installs what is missing with pip (maturin, numpy, pytest, SimpleITK, pynrrd, vtk, dask[distributed],
#   pandas, pyarrow; with --break-system-packages where Debian's pip refuses a plain install).
# - Builds with cargo's dev profile (dependencies at opt-level 3, marus at 1, as the workspace
#   configures it) into the same target directory as `cargo test --workspace`, so after
#   scripts/test.sh only the binding and what its narrower feature set changes (pyo3, numpy, the
#   engine and pipeline) are compiled; a release build would rebuild every dependency (wgpu, naga,
#   ...) a second time.
# - Installs the wheel into a virtual environment under the target directory that sees the system's
#   site-packages (numpy, SimpleITK, pynrrd), so nothing of the machine's Python is replaced.
# Environment: PYTHON (default python3), CARGO_TARGET_DIR (default target/), MARUS_PLUS_DATA (the
# folder of PLUS's regression data, default the repository's data/plus), PYTEST_ARGS (extra pytest arguments), MARUS_CLI (a marus
# binary to compare against instead of building one; scripts/test.sh passes the target/debug/marus
# that `cargo test --workspace --all-features` just built: a separate `cargo build --bin marus`
# resolves other dependency features than the workspace's tests and recompiles most of them),
# MARUS_CLI_CARGO_ARGS (extra arguments for that build), MARUS_REQUIRE_GPU=1 (the GPU/CPU agreement
# test fails instead of skipping when there is no wgpu adapter).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PY=${PYTHON:-python3}
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
step() { printf '\n==> %s\n' "$*"; }

step "python tools"
missing=()
for package in maturin numpy pytest SimpleITK pynrrd vtk "dask[distributed]" pandas pyarrow; do
  module=$package
  [ "$package" = "dask[distributed]" ] && module=distributed
  [ "$package" = pynrrd ] && module=nrrd
  [ "$package" = vtk ] && module=vtkmodules.vtkIOLegacy
  if [ "$package" = maturin ]; then
    "$PY" -m maturin --version >/dev/null 2>&1 || command -v maturin >/dev/null 2>&1 || missing+=("$package")
  else
    "$PY" -c "import $module" 2>/dev/null || missing+=("$package")
  fi
done
if ((${#missing[@]})); then
  echo "installing ${missing[*]}"
  "$PY" -m pip install --quiet "${missing[@]}" ||
    "$PY" -m pip install --quiet --break-system-packages "${missing[@]}"
fi
MATURIN=(maturin)
command -v maturin >/dev/null 2>&1 || MATURIN=("$PY" -m maturin)

if [ -n "${MARUS_CLI:-}" ]; then
  step "the CLI the tests compare against: $MARUS_CLI (given)"
  [ -x "$MARUS_CLI" ] || { echo "MARUS_CLI=$MARUS_CLI is not an executable" >&2; exit 1; }
  MARUS_CLI=$(realpath "$MARUS_CLI")
  export MARUS_CLI
else
  step "cargo build --bin marus (the CLI the tests compare against)"
  cargo build --locked --bin marus ${MARUS_CLI_CARGO_ARGS:-}
  export MARUS_CLI="$TARGET/debug/marus"
fi

step "maturin build (dev profile)"
WHEELS=$(mktemp -d)
trap 'rm -rf "$WHEELS"' EXIT
started=$SECONDS
"${MATURIN[@]}" build --locked --manifest-path python/Cargo.toml --interpreter "$PY" \
  --compatibility linux --strip --out "$WHEELS"
echo "wheel built in $((SECONDS - started)) s: $(ls "$WHEELS")"

step "install the wheel into $TARGET/python-venv"
VENV="$TARGET/python-venv"
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv --system-site-packages "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --no-deps --force-reinstall "$WHEELS"/*.whl

step "pytest python/tests"
# From the repository root, so that `import marus` finds the installed wheel, not python/marus.
"$VENV/bin/python" -m pytest -p no:cacheprovider python/tests ${PYTEST_ARGS:-}
