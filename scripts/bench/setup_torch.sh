#!/usr/bin/env bash
# Creates .venv-torch at the repo root (gitignored by /.venv*) with the pinned PyTorch (CPU use),
# numpy and safetensors from PyPI, for scripts/bench/dp_torch.py. Idempotent: does nothing when the
# venv already imports the pinned versions.
#
# Caveat: PyPI's Linux x86_64 torch wheel is the CUDA build and pulls the nvidia-*/cuda-*/triton
# wheels (about 5 GB on disk in all); there is no CPU-only torch on PyPI, and `pip install --no-deps
# torch` does not import (it needs libcudart/libcublasLt at load time). The CUDA libraries are only
# loaded, never used: dp_torch.py runs on the CPU.
#
# Usage: bash scripts/bench/setup_torch.sh        (env PYTHON=python3.11 to pick the interpreter)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
venv="$root/.venv-torch"
req="$root/scripts/bench/requirements-torch.txt"
py="${PYTHON:-python3}"

want() { sed -n "s/^$1==\([^ ]*\).*/\1/p" "$req"; }
torch_v="$(want torch)"; numpy_v="$(want numpy)"; st_v="$(want safetensors)"

installed_ok() {
    [ -x "$venv/bin/python" ] || return 1
    "$venv/bin/python" - "$torch_v" "$numpy_v" "$st_v" <<'EOF' >/dev/null 2>&1
import sys, importlib.metadata as md
import torch, numpy, safetensors  # noqa: F401  (import must work, not just metadata)
want = dict(zip(["torch", "numpy", "safetensors"], sys.argv[1:]))
sys.exit(0 if all(md.version(k).split("+")[0] == v for k, v in want.items()) else 1)
EOF
}

if installed_ok; then
    echo "setup_torch: $venv already has torch $torch_v, numpy $numpy_v, safetensors $st_v"
    exit 0
fi

if [ ! -x "$venv/bin/python" ]; then
    echo "setup_torch: creating $venv"
    "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --upgrade --quiet pip
"$venv/bin/python" -m pip install -r "$req"

if ! installed_ok; then
    echo "setup_torch: install finished but the pinned versions do not import" >&2
    exit 1
fi
"$venv/bin/python" -c 'import torch; print("setup_torch: torch", torch.__version__, "threads", torch.get_num_threads())'
du -sh "$venv" 2>/dev/null | sed 's/^/setup_torch: venv size /'
