#!/usr/bin/env bash
# The project's one gate: formatting, lints, every test. `.ci/run` runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
# What the tests need beyond cargo (Chromium for the station's browser test, GStreamer).
./scripts/setup.sh
cargo fmt --all -- --check
# Lints twice: as a user builds it (GStreamer off) and with the camera's GStreamer source.
cargo clippy --workspace --all-targets -- -D warnings
cargo clippy --workspace --all-targets --features sketchgrasp-e2e/gstreamer -- -D warnings
# One test build, GStreamer on, so the camera's GStreamer unit tests and its end-to-end test
# run with the rest. Selecting packages with -p resolves features anew and builds most
# dependencies a second time.
cargo test --workspace --no-fail-fast --features sketchgrasp-e2e/gstreamer
