#!/usr/bin/env bash
# Installs what marus needs on a fresh Debian 12 machine, skipping what is already there.
# Debian packages with apt-get (needs root or sudo), Python packages with pip. Idempotent.
set -euo pipefail

APT_PACKAGES=(
  build-essential pkg-config cmake clang libclang-dev   # C/C++ peers, bindgen for the opencv crate
  mesa-vulkan-drivers libvulkan1                        # lavapipe: wgpu's CPU Vulkan adapter
  libopenigtlink-dev                                    # OpenIGTLink reference library (protocol peer tests)
  ros-core python3-rospy python3-rosmaster              # a real ROS 1 master + client (iiwa/Kinect peer tests)
  python3-geometry-msgs python3-sensor-msgs python3-std-msgs python3-genpy
  python3-tf2-msgs libssl-dev                          # Kinect peer test (/tf_static); roslibrust's TLS (openssl-sys)
  libopencv-dev                                         # the `opencv` feature (chessboard / ArUco detection)
  python3 python3-pip python3-venv
)
PIP_PACKAGES=(pyigtl SimpleITK pynrrd maturin numpy pytest vtk onnx "dask[distributed]" pandas pyarrow)

missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
fi

PY=${PYTHON:-python3}
pip_missing=()
for p in "${PIP_PACKAGES[@]}"; do
  mod=$p
  case "$p" in SimpleITK) mod=SimpleITK ;; pynrrd) mod=nrrd ;; vtk) mod=vtkmodules.vtkIOLegacy ;; "dask[distributed]") mod=distributed ;; esac
  "$PY" -c "import $mod" 2>/dev/null || pip_missing+=("$p")
done
if ((${#pip_missing[@]})); then
  echo "setup: installing Python packages: ${pip_missing[*]}"
  "$PY" -m pip install --quiet "${pip_missing[@]}" || "$PY" -m pip install --quiet --break-system-packages "${pip_missing[@]}"
fi

command -v cargo >/dev/null || { echo "setup: cargo not found: install Rust (https://rustup.rs) first" >&2; exit 1; }
echo "setup: done"
