#!/usr/bin/env bash
# Creates (idempotently) the Python virtual environment used by the STAC reference implementation
# (scripts/monitor/stac_reference.py: the fixture generator for crates/monitor/tests and the NumPy baseline
# for the scorer's timings).
#
#   bash scripts/monitor/setup.sh            # venv at <repo>/.venv-monitor
#   VIGIL_MONITOR_VENV=/some/dir bash scripts/monitor/setup.sh
#   PYTHON=python3.12 bash scripts/monitor/setup.sh   # choose the interpreter (default python3)
#
# A second run is fast: when the venv already holds exactly requirements.txt (checked with a
# stamp file holding the hash of requirements.txt, plus an import smoke test) nothing is installed.
set -euo pipefail

script_dir="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo_root="$(cd "$script_dir/../.." && pwd)"
venv="${VIGIL_MONITOR_VENV:-$repo_root/.venv-monitor}"
req="$script_dir/requirements.txt"
python="${PYTHON:-python3}"
stamp="$venv/.vigil-monitor-stamp"

export PIP_DISABLE_PIP_VERSION_CHECK=1

req_hash="$(sha256sum "$req" | cut -d' ' -f1)"

smoke_test() {
    "$venv/bin/python" - <<'PY'
import numpy as np
from scipy.special import logsumexp
assert abs(logsumexp(np.zeros(4)) - np.log(4.0)) < 1e-12
PY
}

if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$req_hash" ]] && smoke_test; then
    echo "monitor venv up to date: $venv"
    exit 0
fi

if [[ ! -x "$venv/bin/python" ]]; then
    echo "creating venv $venv"
    "$python" -m venv "$venv"
fi

# --no-deps: requirements.txt is a complete lock.
"$venv/bin/python" -m pip install --quiet --no-deps -r "$req"

smoke_test
echo "$req_hash" > "$stamp"
echo "monitor venv ready: $venv"
