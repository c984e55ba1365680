#!/usr/bin/env bash
# One command for the peer comparison: builds pliant (release), the zenoh chain (its own
# workspace, ~300 crates, several minutes the first time) and runs pliant-compare.
# Usage: bench/peers/run.sh [--rate 1000] [--duration 10] [--out bench/results/peers]
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --workspace
cargo build --release --manifest-path bench/peers/zenoh_chain/Cargo.toml
exec target/release/pliant-compare "$@"
