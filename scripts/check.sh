#!/usr/bin/env bash
# The project's one gate: formatting, lints, every test. `.ci/run` runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace --no-fail-fast
