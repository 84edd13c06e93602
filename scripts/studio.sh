#!/usr/bin/env bash
# Builds ttt-studio and opens the viewer on the bundled demo scene (or runs the
# arguments given, e.g. `scripts/studio.sh view my.ply` or `scripts/studio.sh render ...`).
#
# It builds with `cargo test --no-run` so that this command and the test
# command (scripts/test.sh) share one build: a plain `cargo run` resolves
# other features for the shared crates and would compile the stack twice.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-system.sh
cargo test --workspace --locked --no-run
if (( $# == 0 )); then
  set -- view assets/demo.ply
fi
exec "${CARGO_TARGET_DIR:-target}/debug/ttt-studio" "$@"
