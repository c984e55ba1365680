#!/usr/bin/env bash
# One command for the peer comparison: builds pliant (release), the copper-rs chain and the
# zenoh chain (each its own workspace: ~100 and ~300 crates, several minutes the first time),
# checks that copper-rs's thesis loop computes what pliant's does, and runs pliant-compare,
# which measures them in alternating rounds in one run.
# Usage: bench/peers/run.sh [--rate 1000] [--duration 10] [--rounds 5] [--workload all|trivial|thesis]
#        [--out bench/results/peers]
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --workspace
cargo build --release --manifest-path bench/peers/copper_chain/Cargo.toml
cargo build --release --manifest-path bench/peers/zenoh_chain/Cargo.toml

# The thesis loop on copper-rs steps pliant's own plugin libraries; on the simulated clock both
# must write the same run log, row for row, or the comparison is not of the same workload.
check=$(mktemp -d)
trap 'rm -rf "$check"' EXIT
for scenario in compliance_circles detour_1 detour_2; do
  if ! target/release/pliant run --scenario "$scenario" --var "run_name=peer_check_$scenario" \
       >/dev/null 2>"$check/err"; then
    cat "$check/err" >&2
    exit 1
  fi
  rows=$(wc -l < "runs/peer_check_$scenario/log.csv")
  dir=$(bench/peers/copper_chain/target/release/copper_chain --chain thesis --check "$rows" \
        --scenario "scenarios/$scenario.ron" 2>/dev/null | tail -n 1)
  if ! cmp -s "$dir/log.csv" "runs/peer_check_$scenario/log.csv"; then
    echo "copper-rs's thesis loop wrote another run log than pliant's on $scenario:" >&2
    echo "  $dir/log.csv against runs/peer_check_$scenario/log.csv" >&2
    exit 1
  fi
  echo "$scenario: copper-rs's thesis loop writes pliant's run log ($rows lines, identical)"
  rm -rf "runs/peer_check_$scenario" "$(dirname "$dir")"
done

exec target/release/pliant-compare "$@"
