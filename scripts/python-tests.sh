#!/usr/bin/env bash
# Runs the marus Python binding's pytest suite (python/tests) against the package installed into a
# virtual environment, and the `marus` CLI built by cargo.
#
# - Installs what is missing with pip (numpy, pytest, SimpleITK, pynrrd, vtk, dask[distributed], pandas,
#   pyarrow, and maturin when it builds the wheel; with --break-system-packages where Debian's pip
#   refuses a plain install).
# - The package is either
#   - the wheel maturin builds (the default): cargo's dev profile, into the same target directory as
#     `cargo test --workspace`; maturin compiles the binding alone, whose narrower feature set
#     recompiles most dependencies (wgpu, naga, ...) once more; or
#   - MARUS_PYTHON_MODULE, the extension module the workspace's own build already made
#     (target/debug/lib_marus.so; scripts/test.sh passes it), laid out as the wheel lays it out:
#     python/marus/ with the module as marus/_marus<EXT_SUFFIX>. Nothing is compiled again.
# - The virtual environment lives under the target directory and sees the system's site-packages
#   (numpy, SimpleITK, pynrrd), so nothing of the machine's Python is replaced.
# Environment: PYTHON (default python3), CARGO_TARGET_DIR (default target/), MARUS_PYTHON_MODULE (see
# above), MARUS_PLUS_DATA (the folder of PLUS's regression data, default the repository's data/plus),
# PYTEST_ARGS (extra pytest arguments), MARUS_CLI (a marus binary to compare against instead of
# building one; scripts/test.sh passes the target/debug/marus that its workspace build made: a separate
# `cargo build --bin marus` resolves other dependency features than the workspace's tests and
# recompiles most of them), MARUS_CLI_CARGO_ARGS (extra arguments for that build),
# MARUS_REQUIRE_GPU=1 (the GPU/CPU agreement test fails instead of skipping when there is no wgpu
# adapter).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PY=${PYTHON:-python3}
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
step() { printf '\n==> %s\n' "$*"; }

step "python tools"
missing=()
packages=(numpy pytest SimpleITK pynrrd vtk "dask[distributed]" pandas pyarrow)
[ -z "${MARUS_PYTHON_MODULE:-}" ] && packages=(maturin "${packages[@]}")
for package in "${packages[@]}"; do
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

VENV="$TARGET/python-venv"
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv --system-site-packages "$VENV"
fi
if [ -n "${MARUS_PYTHON_MODULE:-}" ]; then
  step "install python/marus with the module $MARUS_PYTHON_MODULE (given) into $VENV"
  [ -f "$MARUS_PYTHON_MODULE" ] || { echo "MARUS_PYTHON_MODULE=$MARUS_PYTHON_MODULE is not a file" >&2; exit 1; }
  site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  suffix=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_config_var("EXT_SUFFIX"))')
  # A wheel installed before would leave its metadata claiming files this copy replaces.
  rm -rf "$site/marus" "$site"/marus-*.dist-info
  cp -r python/marus "$site/marus"
  find "$site/marus" -name __pycache__ -prune -exec rm -rf {} +
  cp "$MARUS_PYTHON_MODULE" "$site/marus/_marus$suffix"
else
  MATURIN=(maturin)
  command -v maturin >/dev/null 2>&1 || MATURIN=("$PY" -m maturin)
  step "maturin build (dev profile)"
  WHEELS=$(mktemp -d)
  trap 'rm -rf "$WHEELS"' EXIT
  started=$SECONDS
  "${MATURIN[@]}" build --locked --manifest-path python/Cargo.toml --interpreter "$PY" \
    --compatibility linux --strip --out "$WHEELS"
  echo "wheel built in $((SECONDS - started)) s: $(ls "$WHEELS")"
  step "install the wheel into $VENV"
  "$VENV/bin/python" -m pip install --quiet --no-deps --force-reinstall "$WHEELS"/*.whl
fi

step "pytest python/tests"
# From the repository root, so that `import marus` finds the installed package, not python/marus.
"$VENV/bin/python" -m pytest -p no:cacheprovider python/tests ${PYTEST_ARGS:-}
