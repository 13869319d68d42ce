#!/usr/bin/env bash
# Creates .venv (if missing) and installs gsf with every extra (model, sim, ray, tensorboard, rerun, dev), plus the
# one system library open3d needs. Used by `make demo` and `make test`; safe to rerun.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

have_libusb() { ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so'; }
if ! have_libusb; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        echo "setup: installing libusb-1.0-0 (needed by open3d) with apt-get"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
    else
        echo "setup: open3d needs the system library libusb-1.0-0; install it (e.g. 'sudo apt-get install libusb-1.0-0') and rerun." >&2
        exit 1
    fi
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "setup: creating $VENV"
    "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
# torch first and pinned: the CPU build of 2.13.0 lies on this machine's disk, while an open
# range would pull a CUDA build of several GB.
if ! "$VENV/bin/python" -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.13.0")' 2>/dev/null; then
    echo "setup: installing torch==2.13.0"
    "${PIP[@]}" torch==2.13.0
fi
echo "setup: installing gsf with its model, sim, ray, tensorboard, rerun and dev extras"
"${PIP[@]}" -e '.[model,sim,ray,tensorboard,rerun,dev]'
touch "$VENV/.installed"
