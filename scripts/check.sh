#!/usr/bin/env bash
# The project's one gate: formatting, lints, every test. `.ci/run` runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
# What the tests need beyond cargo (Chromium for the station's browser test, GStreamer).
./scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace --no-fail-fast
# The camera's GStreamer source, off by default: its lints, unit tests and end-to-end test.
cargo clippy -p sketchgrasp-camera -p sketchgrasp-e2e --features gstreamer --all-targets -- -D warnings
cargo test -p sketchgrasp-camera --features gstreamer
cargo test -p sketchgrasp-e2e --features gstreamer --test gst_camera
