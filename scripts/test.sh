#!/usr/bin/env bash
# All of gracenav's tests: the Rust workspace (unit, integration,
# multi-process), then the Python client's against the same binaries.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/gracenav-target}"
cargo test --workspace --all-targets
./scripts/python-tests.sh
