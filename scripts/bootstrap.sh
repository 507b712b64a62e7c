#!/usr/bin/env bash
# Set up everything qam needs on a fresh Debian machine (idempotent; run by `make`).
set -euo pipefail
VENV="${1:-.venv}"

need_apt=()
# open3d imports libusb-1.0 (ImportError: libusb-1.0.so.0 without it)
dpkg -s libusb-1.0-0 >/dev/null 2>&1 || need_apt+=(libusb-1.0-0)
command -v node >/dev/null 2>&1 || need_apt+=(nodejs npm)
# the tests open report.html in a real browser (playwright-core drives Debian's chromium)
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "bootstrap: installing Debian packages: ${need_apt[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "bootstrap: creating $VENV"
  python3 -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
echo "bootstrap: installing pinned Python dependencies (requirements.lock)"
"$VENV/bin/python" -m pip install -q -r requirements.lock
"$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation -e . 2>/dev/null \
  || "$VENV/bin/python" -m pip install -q --no-deps -e .
"$VENV/bin/rerun" analytics disable >/dev/null 2>&1 || true
"$VENV/bin/python" -c "import zenoh, mcap, rerun, pybullet, pinocchio, ruckig, open3d, cv2, torch, pydantic" \
  || { echo "bootstrap: a dependency does not import" >&2; exit 1; }
echo "bootstrap: ready"
