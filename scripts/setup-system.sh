#!/usr/bin/env bash
# Installs the system packages ttt-studio needs on Debian/Ubuntu (as root or via sudo):
#   lavapipe (software Vulkan) so wgpu has an adapter on machines without a GPU,
#   the X11/xkb libraries winit loads at run time, zenity for the file dialog
#   where no desktop portal runs, (with --gui-test) Xvfb + ImageMagick to look
#   at the window headless, and (with --mpi) Open MPI and libclang for the
#   sequence-parallel build (`--features mpi`). Skips packages already installed.
set -euo pipefail
packages=(mesa-vulkan-drivers libvulkan1 libx11-6 libx11-xcb1 libxcursor1 libxrandr2 libxi6 libxkbcommon0 libxkbcommon-x11-0 zenity)
for flag in "$@"; do
  case "$flag" in
    --gui-test) packages+=(xvfb xauth imagemagick) ;;
    --mpi) packages+=(openmpi-bin libopenmpi-dev libclang-dev) ;;
  esac
done
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if (( ${#missing[@]} == 0 )); then
  exit 0
fi
if ! command -v apt-get >/dev/null; then
  echo "setup-system: please install the equivalents of: ${missing[*]}" >&2
  exit 0
fi
sudo=""
if [[ $(id -u) -ne 0 ]]; then sudo="sudo"; fi
echo "setup-system: installing ${missing[*]}" >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
