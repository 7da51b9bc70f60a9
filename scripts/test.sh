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
cargo test --release --workspace --locked "$@"
