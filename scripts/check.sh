#!/usr/bin/env bash
# The project's one gate: formatting, lints, every test. `.ci/run` runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
# What the tests need beyond cargo (Chromium and ChromeDriver for the station's browser test).
./scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace --no-fail-fast
