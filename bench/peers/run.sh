#!/usr/bin/env bash
# One command for the peer comparison: builds pliant (release), the copper-rs chain and the
# zenoh chain (each its own workspace: ~100 and ~300 crates, several minutes the first time)
# and runs pliant-compare, which measures them in alternating rounds in one run.
# Usage: bench/peers/run.sh [--rate 1000] [--duration 10] [--out bench/results/peers]
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --workspace
cargo build --release --manifest-path bench/peers/copper_chain/Cargo.toml
cargo build --release --manifest-path bench/peers/zenoh_chain/Cargo.toml
exec target/release/pliant-compare "$@"
