#!/usr/bin/env bash
# Creates the venv for scripts/curate/trak_torch.py: MadryLab traker 0.3.2 (CPU path, no fast_jl) with
# the pinned torch / numpy / safetensors / tqdm from scripts/curate/requirements-trak.txt. The venv lives
# OUTSIDE the repo: $TRAK_VENV, default /work/venvs/trak. Idempotent: does nothing when the venv already
# imports the pinned versions.
#
# Caveat (as scripts/bench/setup_torch.sh): PyPI's Linux x86_64 torch wheel is the CUDA build and pulls
# the nvidia-*/cuda-*/triton wheels (about 5 GB on disk); only the CPU is used.
#
# Usage: bash scripts/curate/setup_trak.sh     (env PYTHON=python3.11 to pick the interpreter,
#                                               env TRAK_VENV=/path/to/venv to move the venv)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${TRAK_VENV:-/work/venvs/trak}"
req="$here/requirements-trak.txt"
py="${PYTHON:-python3}"

pins="$(sed -n 's/^\([A-Za-z0-9_.-]*\)==\([^ ]*\).*/\1=\2/p' "$req" | tr '\n' ' ')"

installed_ok() {
    [ -x "$venv/bin/python" ] || return 1
    # shellcheck disable=SC2086
    "$venv/bin/python" - $pins <<'PYEOF' >/dev/null 2>&1
import sys, importlib.metadata as md
import torch, numpy, safetensors, tqdm, trak  # noqa: F401  (import must work, not just metadata)
from trak import TRAKer  # noqa: F401
from trak.projectors import BasicProjector, AbstractProjector  # noqa: F401
want = dict(a.split("=", 1) for a in sys.argv[1:])
sys.exit(0 if all(md.version(k).split("+")[0] == v for k, v in want.items()) else 1)
PYEOF
}

if installed_ok; then
    echo "setup_trak: $venv already has the pins of $req ($pins)"
    exit 0
fi

if [ ! -x "$venv/bin/python" ]; then
    echo "setup_trak: creating $venv"
    mkdir -p "$(dirname "$venv")"
    "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --upgrade --quiet pip
"$venv/bin/python" -m pip install -r "$req"

if ! installed_ok; then
    echo "setup_trak: install finished but the pinned versions do not import" >&2
    exit 1
fi
"$venv/bin/python" -c 'import torch, trak, importlib.metadata as md; print("setup_trak: torch", torch.__version__, "traker", md.version("traker"), "threads", torch.get_num_threads())'
du -sh "$venv" 2>/dev/null | sed 's/^/setup_trak: venv size /'
