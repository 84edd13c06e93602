#!/usr/bin/env bash
# Coverage-guided fuzzing of every parser that reads user input (fuzz/).
#
#   scripts/fuzz.sh [RUNS] [TARGET...]
#
# RUNS executions per target (default 2000: the short version CI runs after
# the tests, so a new panic fails the build); docs/robustness.md records the
# long campaigns (1,000,000 each). libFuzzer stops at the first crash, hang
# (-timeout) or out-of-memory (-rss_limit_mb / -malloc_limit_mb) and the
# script fails. cargo-fuzz drives libFuzzer; on the stable toolchain the
# sanitizer flags it passes need RUSTC_BOOTSTRAP=1 (no nightly is installed).
# New inputs go to target/fuzz-corpus/TARGET; fuzz/corpus/TARGET (the seeds)
# and fuzz/regressions/TARGET (every crash found, fixed), both committed, are
# only read.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS="${1:-2000}"
shift || true
if ! command -v cargo-fuzz >/dev/null 2>&1; then
  cargo install cargo-fuzz --version =0.13.2 --locked
fi
export RUSTC_BOOTSTRAP=1
cd fuzz
TARGETS=("$@")
if [[ ${#TARGETS[@]} -eq 0 ]]; then
  mapfile -t TARGETS < <(cargo fuzz list)
fi
cargo fuzz build -O
for t in "${TARGETS[@]}"; do
  work="../target/fuzz-corpus/$t"
  mkdir -p "$work"
  start=$(date +%s)
  # -timeout: an input taking 10 s is a hang; 2 GB of RSS or one 2 GB allocation is an OOM.
  # The committed crash inputs run first, every time.
  inputs=("corpus/$t")
  [[ -d "regressions/$t" ]] && inputs+=("regressions/$t")
  cargo fuzz run -O "$t" "$work" "${inputs[@]}" -- \
    -runs="$RUNS" -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=2048 -print_final_stats=1 \
    > "../target/fuzz-$t.log" 2>&1 || { tail -40 "../target/fuzz-$t.log"; echo "fuzz.sh: $t FAILED" >&2; exit 1; }
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "../target/fuzz-$t.log" | grep -o '[0-9]*$' || echo "?")
  peak=$(grep -o 'stat::peak_rss_mb: *[0-9]*' "../target/fuzz-$t.log" | grep -o '[0-9]*$' || echo "?")
  echo "fuzz.sh: $t: $execs executions, 0 crashes, peak RSS ${peak} MB, $(( $(date +%s) - start )) s"
done
