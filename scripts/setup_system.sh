#!/usr/bin/env bash
# Install the Debian packages this project needs beyond Python, when they are missing.
#
#   scripts/setup_system.sh run    # libusb-1.0-0 (open3d: the workbench's inspect panel)
#   scripts/setup_system.sh test   # + chromium, chromium-driver (browser end-to-end tests)
#
# Both also need the venv module of $PYTHON (python3-venv on Debian). Used by `make run`,
# `make test` and .ci/run. With everything present it only checks (a few milliseconds). When a
# package is missing it installs it with apt-get as root, or with `sudo -n` (sudo without a
# password); otherwise it stops with one line naming the command to run.
set -euo pipefail
mode="${1:-test}"
case "$mode" in run | test) ;; *) echo "usage: $0 run|test" >&2; exit 2 ;; esac
PYTHON="${PYTHON:-python3}"
CHROMIUM="${CHROMIUM:-/usr/bin/chromium}"  # the browser the tests drive (workbench/screenshot.py)

need=()
if ! "$PYTHON" -c 'import ensurepip, venv' >/dev/null 2>&1; then
  need+=(python3-venv)
fi
has_lib() {
  { ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null || true; } | grep -q "$1" && return 0
  compgen -G "/usr/lib/*/$1" >/dev/null || compgen -G "/usr/lib/$1" >/dev/null
}
has_lib 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
if [ "$mode" = test ] && [ ! -x "$CHROMIUM" ]; then
  need+=(chromium chromium-driver)
fi
[ ${#need[@]} -eq 0 ] && exit 0

if ! command -v apt-get >/dev/null 2>&1; then
  echo "error: missing system packages (Debian names): ${need[*]}; install them with your package manager" >&2
  exit 1
fi
if [ "$(id -u)" -eq 0 ]; then
  run=()
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
  run=(sudo -n)
else
  echo "error: missing Debian packages; run: sudo apt-get update && sudo apt-get install -y ${need[*]}" >&2
  exit 1
fi
echo "installing Debian packages: ${need[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
"${run[@]}" apt-get update -qq
"${run[@]}" apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
