#!/usr/bin/env bash
# The whole test suite: Rust (unit, integration, property tests) then the Python checks against
# standard tools (evo, pymap3d, mcap-ros2-support). Run from the repository root.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --locked
MINENAV_BIN="${MINENAV_BIN:-target/debug/minenav}" python3 -m pytest -q tests/python
