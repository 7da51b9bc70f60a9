#!/usr/bin/env python3
"""Check that the three builds CI makes resolve the same features for every shared dependency.

`scripts/test.sh` runs `cargo test --workspace --exclude vigil-py`, then `maturin develop` builds vigil-py
alone, and CI's quickstart runs `cargo run -p vigil`. Cargo resolves features per invocation: a dependency
that one invocation builds with another feature set is compiled again, with everything above it (minutes on
2 cores). The feature pins in crates/cli/Cargo.toml and crates/py/Cargo.toml keep the sets equal; this
script fails, naming the package and both feature lists, when a dependency change breaks that.
"""

import subprocess
import sys

INVOCATIONS = {
    "cargo test --workspace --exclude vigil-py": ["--workspace", "--exclude", "vigil-py", "-e", "normal,build,dev"],
    "maturin develop (vigil-py)": ["-p", "vigil-py", "-e", "normal,build"],
    "cargo run -p vigil": ["-p", "vigil", "-e", "normal,build"],
}


def features(args):
    out = subprocess.run(
        ["cargo", "tree", "--locked", "--prefix", "none", "--no-dedupe", "-f", "{p}|{f}", *args],
        check=True, capture_output=True, text=True,
    ).stdout
    table = {}
    for line in out.splitlines():
        if "|" not in line:
            continue
        package, feats = line.rsplit("|", 1)
        package = package.replace(" (*)", "").strip()
        if "(/" in package:  # a workspace member: built per invocation anyway
            continue
        table.setdefault(package, set()).add(feats.strip())
    return table


def main():
    tables = {name: features(args) for name, args in INVOCATIONS.items()}
    names = list(tables)
    first, later = names[0], names[1:]
    bad = 0
    # The test build runs first: every feature set a later build needs must be one it built (a package
    # can appear with two sets, one built for the host, for a build script or proc macro, one for the
    # target).
    for b in later:
        for package in sorted(tables[first].keys() & tables[b].keys()):
            fa, fb = tables[first][package], tables[b][package]
            if not fb <= fa:
                bad += 1
                print(f"{package}: [{' / '.join(sorted(fb))}] in `{b}` but only [{' / '.join(sorted(fa))}] in `{first}`")
    if bad:
        print(f"{bad} shared dependencies differ in features: add pins (crates/cli or crates/py Cargo.toml)")
        sys.exit(1)
    print(f"features agree across {len(names)} invocations")


if __name__ == "__main__":
    main()
