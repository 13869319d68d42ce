#!/usr/bin/env bash
# nuscenes-devkit in its own environment (it pins numpy < 2; gsf uses numpy 2), for the tests
# that check gsf's nuScenes protocol and results export against the devkit itself. Where the
# package index cannot be reached the environment is left out and those tests skip, saying so.
set -uo pipefail
cd "$(dirname "$0")/.."
ENV=${NUSC_VENV:-.venv-nuscenes}
PYTHON=${PYTHON:-python3}
[ -f "$ENV/.installed" ] && exit 0
rm -rf "$ENV"
LOG=$(mktemp)
if "$PYTHON" -m venv "$ENV" >"$LOG" 2>&1 \
    && "$ENV/bin/pip" install --quiet --disable-pip-version-check \
        "numpy<2" "nuscenes-devkit==1.2.0" >>"$LOG" 2>&1 \
    && "$ENV/bin/python" -c "import nuscenes.eval.detection.algo" >>"$LOG" 2>&1; then
    touch "$ENV/.installed"
    echo "nuscenes-devkit environment ready in $ENV"
else
    grep -v "^WARNING: Location" "$LOG" | tail -5 >&2
    echo "warning: could not build the nuscenes-devkit environment in $ENV; the devkit tests will skip" >&2
    rm -rf "$ENV"
fi
rm -f "$LOG"
exit 0
