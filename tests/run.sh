#!/usr/bin/env bash
# The project's one test command (README.md): Rust unit and end-to-end tests, then the
# Python reference checks (pymavlink and MAVProxy over UDP, pymap3d geodesy, gnss-lib-py
# WLS, the mcap reader, pycocotools on the datasets, OpenCV with real thermal frames,
# allantools on the IMU) in a
# virtual environment that this script creates on first use (.venv, from PyPI).
set -euo pipefail
cd "$(dirname "$0")/.."

# Mesa's Vulkan drivers warn on stderr when no XDG runtime dir exists (headless CI). The
# sartwin binary gives itself one (scenarios/src/main.rs; tested in scenarios/tests/cli.rs);
# this keeps the in-process render tests' logs quiet too.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"

cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets -- -D warnings
cargo build --release --workspace --all-targets
cargo test --release --workspace

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import pymavlink, pymap3d, mcap, mcap_protobuf, jsonschema, pytest, MAVProxy, gnss_lib_py, pycocotools, cv2, allantools, scipy, rasterio, pycolmap, pykml, lxml" 2>/dev/null; then
  python3 -m venv .venv
  .venv/bin/pip install --quiet --upgrade pip
  .venv/bin/pip install --quiet -r tests/py/requirements.txt
fi
cd tests/py
MAVLINK20=1 ../../.venv/bin/python -m pytest -q -p no:cacheprovider
