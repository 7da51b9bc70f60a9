#!/usr/bin/env bash
# Creates (idempotently) the Python virtual environment used by the gym-pusht fidelity check
# (scripts/fidelity/compare.py), the reset fixture generator (scripts/fixtures/gym_pusht_resets.py)
# and the benchmark baseline (scripts/fidelity/bench_gym_pusht.py).
#
#   bash scripts/fidelity/setup.sh            # venv at <repo>/.venv-fidelity
#   VIGIL_FIDELITY_VENV=/some/dir bash scripts/fidelity/setup.sh
#   PYTHON=python3.12 bash scripts/fidelity/setup.sh   # choose the interpreter (default python3)
#
# A second run is fast: when the venv already holds exactly requirements.txt (checked with a
# stamp file holding the hash of requirements.txt, plus an import smoke test) nothing is installed.
set -euo pipefail

script_dir="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo_root="$(cd "$script_dir/../.." && pwd)"
venv="${VIGIL_FIDELITY_VENV:-$repo_root/.venv-fidelity}"
req="$script_dir/requirements.txt"
python="${PYTHON:-python3}"
stamp="$venv/.vigil-fidelity-stamp"

# gym-pusht imports pygame and cv2 at import time: keep both headless and quiet.
export SDL_VIDEODRIVER="${SDL_VIDEODRIVER:-dummy}"
export PYGAME_HIDE_SUPPORT_PROMPT=1
export PIP_DISABLE_PIP_VERSION_CHECK=1

req_hash="$(sha256sum "$req" | cut -d' ' -f1)"

smoke_test() {
    "$venv/bin/python" - <<'PY'
import warnings
warnings.filterwarnings("ignore")
import cv2  # noqa: F401  (opencv-python-headless: must import without libGL)
import gymnasium as gym
import numpy as np
import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)
env = gym.make("gym_pusht/PushT-v0", obs_type="state")
obs, _ = env.reset(seed=0)
obs, *_ = env.step(np.array([256.0, 256.0]))
assert obs.shape == (5,), obs
env.close()
PY
}

if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$req_hash" ]] && smoke_test; then
    echo "fidelity venv up to date: $venv"
    exit 0
fi

if [[ ! -x "$venv/bin/python" ]]; then
    echo "creating venv $venv"
    "$python" -m venv "$venv"
fi

# --no-deps: requirements.txt is a complete lock (it swaps opencv-python for the headless wheel).
"$venv/bin/python" -m pip install --quiet --no-deps -r "$req"
# If the venv held packages that shadow the headless wheel (opencv-python), remove them.
if "$venv/bin/python" -m pip show --quiet opencv-python >/dev/null 2>&1; then
    "$venv/bin/python" -m pip uninstall --quiet -y opencv-python
    "$venv/bin/python" -m pip install --quiet --no-deps --force-reinstall \
        "$(grep -E '^opencv-python-headless==' "$req")"
fi

smoke_test
echo "$req_hash" > "$stamp"
echo "fidelity venv ready: $venv"
