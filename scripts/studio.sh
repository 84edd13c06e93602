#!/usr/bin/env bash
# Builds ttt-studio and opens the workbench on the bundled procedural scene
# (assets/scenes/procedural-objects, shipped inside the binary) with the bundled model: press Play to
# stream it. Or runs the arguments given, e.g. `scripts/studio.sh view my.ply`
# or `scripts/studio.sh reconstruct ...`.
#
# It builds with `cargo test --no-run` so that this command and the test
# command (scripts/test.sh) share one build: a plain `cargo run` resolves
# other features for the shared crates and would compile the stack twice.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-system.sh
# Vulkan/EGL loaders complain without a runtime dir on headless machines (as in scripts/test.sh).
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"
mkdir -p -m 0700 "$XDG_RUNTIME_DIR"
cargo test --workspace --locked --no-run
bin="${CARGO_TARGET_DIR:-target}/debug/ttt-studio"
if (( $# == 0 )); then
  set -- view
fi
exec "$bin" "$@"
