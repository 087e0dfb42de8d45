#!/usr/bin/env bash
# Set up posegrasp on a fresh machine: system libraries, a venv in .venv, the project.
# Idempotent; safe to run again. Needs Python 3.11 and the package registries.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3

# open3d needs libusb-1.0 at import time; libgomp for its OpenMP kernels.
need=()
for lib in libusb-1.0.so.0 libgomp.so.1; do
    ldconfig -p 2>/dev/null | grep -q "$lib" || need+=("$lib")
done
if [ ${#need[@]} -gt 0 ]; then
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "bootstrap: installing system packages for: ${need[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 libgomp1 >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
    echo "bootstrap: creating .venv with $($PY --version)"
    "$PY" -m venv .venv
fi
if [ ! -f .venv/.posegrasp-installed ] || [ pyproject.toml -nt .venv/.posegrasp-installed ]; then
    echo "bootstrap: installing posegrasp and its pinned dependencies"
    .venv/bin/python -m pip install -q --upgrade pip >/dev/null
    .venv/bin/python -m pip install -q -e '.[dev]'
    touch .venv/.posegrasp-installed
fi
.venv/bin/python -c "import open3d, gtsam, pybullet, zenoh, rosbags" >/dev/null
echo "bootstrap: ready (.venv)"
