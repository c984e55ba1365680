#!/usr/bin/env bash
# Regenerates every published benchmark report in bench/results/ (about 10 minutes; the peer
# comparison builds copper-rs and zenoh the first time, several minutes more). Run it on a
# quiet machine; figures from one run are comparable with each other, not across machines.
# Usage: bench/reproduce.sh [seconds per measurement, default 10]
set -euo pipefail
cd "$(dirname "$0")/.."
D="${1:-10}"
cargo build --release --workspace
P=target/release/pliant
$P bench bench/chain9.ron --duration "$D" --wait spin --wait sleep --baseline --observer --out bench/results/chain9
$P bench bench/chain9_two_processes.ron --duration "$D" --wait spin --wait sleep --out bench/results/chain9-two-processes
$P bench bench/chain9_per_stage.ron --duration "$D" --out bench/results/chain9-per-stage
$P bench pipeline.ron --from sensor --to drive --duration "$D" --wait spin --wait sleep --baseline --out bench/results/thesis
$P bench pipeline.ron --from sensor --to drive --duration "$D" --wait spin --rate 8000 --baseline --out bench/results/thesis-8khz
$P bench pipeline.ron --from sensor --to drive --duration "$D" --wait spin --stage-timing --out bench/results/thesis-stages
$P bench bench/thesis_hybrid.ron --to drive --duration "$D" --out bench/results/thesis-hybrid
$P bench bench/thesis_per_stage.ron --to drive --duration "$D" --out bench/results/thesis-per-stage
$P bench pipeline.ron --from sensor --to drive --wait spin --search --search-seconds 3 --duration 3 --out bench/results/thesis-rate-search
bench/peers/run.sh --duration "$D" --out bench/results/peers
# The machine around each round (steal, busy) in short rounds: what the median's spread follows.
target/release/pliant-compare --rounds 7 --duration 2 --out bench/results/peers-machine
# A remote group's link over loopback (two hosts, their zenoh bridges).
target/release/pliant-remote --targets 300 --out bench/results/remote
# Criterion: per-stage steps and the framework's per-tick and per-stage cost.
cargo bench -p pliant-bench 2>&1 | grep -E "^[a-z_/0-9+-]+ +time:|^[a-z_]+(/[a-z_0-9+-]+)+$|time:" | tee bench/results/criterion.txt
