#!/usr/bin/env bash
# Builds ttt-studio and opens the viewer on the bundled demo scene (or on the
# arguments given, e.g. `scripts/studio.sh view my.ply` or `scripts/studio.sh render ...`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-system.sh
if (( $# == 0 )); then
  set -- view assets/demo.ply
fi
exec cargo run --locked -p ttt-studio -- "$@"
