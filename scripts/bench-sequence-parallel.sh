#!/usr/bin/env bash
# Sequence parallelism measured: the small config (d 256, 6 layers, 8 + 8 views 128x128, random
# weights) through `forward --distributed` under mpirun -np 1, 2, 3 (one thread per rank, RUNS
# runs each), then the scaling model (recon/distributed/benches/scaling.rs) from those runs and
# this machine's rates. Needs Open MPI and libclang (scripts/setup-system.sh --mpi).
#   scripts/bench-sequence-parallel.sh [RUNS] [OUT.json]
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-3}"
out="${2:-docs/bench-sequence-parallel.json}"
work="$PWD/target/bench-sequence-parallel"
rm -rf "$work" && mkdir -p "$work/runs"
cargo bench -q -p ttt-model --bench forward -- --write-small "$work/small"
cargo build -q --release -p ttt-studio --features mpi
for n in 1 2 3; do
  for r in $(seq 1 "$runs"); do
    mpirun --allow-run-as-root --oversubscribe -np "$n" -x RAYON_NUM_THREADS=1 target/release/ttt-studio forward \
      --checkpoint "$work/small/model.safetensors" --config "$work/small/config.json" \
      --inputs "$work/small/inputs.safetensors" --out "$work/out-$n.safetensors" \
      --distributed --report-json "$work/runs/$n-$r.json" 2>&1 | grep '^ranks:'
  done
done
cargo bench -q -p ttt-distributed --bench scaling -- --runs "$work/runs" --out "$out"
