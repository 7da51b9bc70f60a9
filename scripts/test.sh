#!/usr/bin/env bash
# vigil's test command (the README's second command): installs what the tests need, then runs them.
# Works on a fresh machine: Rust toolchain (rust-toolchain.toml), python3 with pip.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# The interop tests open vigil's parquet files with pyarrow and read a fixture pyarrow wrote.
if ! python3 -c "import pyarrow" 2>/dev/null; then
    echo "installing pyarrow (interop tests)" >&2
    python3 -m pip install --quiet --disable-pip-version-check pyarrow
fi

# Release build: the numeric tests are ~35x slower in debug, and the release build is shared with `vigil`.
# vigil-py has no Rust tests (it is a Python extension): pytest tests it below.
cargo test --release --workspace --locked --exclude vigil-py "$@"

# The Python package (crates/py): a venv of its own with the pinned test requirements (made once, and
# again when the requirements change), the extension built into it by maturin from the same release
# build (the feature pins in crates/cli and crates/py keep the two builds' dependencies identical, checked
# by scripts/ci/check_features.py), then pytest. VIGIL_SKIP_PYTHON=1 skips this part.
if [[ "${VIGIL_SKIP_PYTHON:-0}" != 1 ]]; then
    venv="target/py-venv"
    req="crates/py/requirements-test.txt"
    stamp="$venv/.vigil-requirements"
    want="$(sha256sum "$req" | cut -d' ' -f1)"
    if [[ ! -x "$venv/bin/python" || "$(cat "$stamp" 2>/dev/null)" != "$want" ]]; then
        echo "creating the Python test venv $venv" >&2
        python3 -m venv "$venv"
        "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps -r "$req"
        echo "$want" > "$stamp"
    fi
    VIRTUAL_ENV="$PWD/$venv" "$venv/bin/maturin" develop --release --locked --quiet \
        -m crates/py/Cargo.toml
    "$venv/bin/python" -m pytest -q crates/py/tests
fi
