#!/usr/bin/env bash
# The test suite: installs the system packages the GPU and snapshot tests
# need (lavapipe), checks formatting and lints (warnings denied), runs every
# test of the workspace, the MPI tests (installing Open MPI), then each fuzz
# target briefly (docs/robustness.md).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-system.sh
# Vulkan/EGL loaders complain without a runtime dir on headless machines.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"
mkdir -p -m 0700 "$XDG_RUNTIME_DIR"
if [[ ! -d ../shared/data ]]; then
  echo "test.sh: ../shared/data is not beside the checkout: the tests on the real capture pass without running (each says why with -- --nocapture)" >&2
fi
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo test --workspace --locked
# Sequence parallelism under mpirun -np 1/2/3 (Open MPI and libclang from the system
# packages; the default build above needs no MPI).
bash scripts/setup-system.sh --mpi
# (--workspace, so that every shared crate keeps the features of the builds above and
# only the crates behind the feature are compiled again.)
cargo clippy --workspace --all-targets --features ttt-studio/mpi --locked -- -D warnings
cargo test --workspace --features ttt-studio/mpi --locked --test distributed
# Every parser under libFuzzer for a fixed number of runs (and the committed
# regression inputs): a new panic, hang or runaway allocation fails here.
./scripts/fuzz.sh 2000
