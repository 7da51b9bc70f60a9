#!/usr/bin/env python3
"""Checks that ARCHITECTURE.md's crate table matches the workspace: one row per member, with its path,
and a "depends on" column that lists exactly the crate's [dependencies] (normal, not dev), leaving out
the feature pins (dependencies no code uses, named in [package.metadata.cargo-machete] ignored; see
scripts/ci/check_features.py).

Run from the repository root (CI does): python3 scripts/ci/check_architecture.py
"""
import pathlib
import re
import sys
import tomllib

root = pathlib.Path(__file__).resolve().parents[2]
workspace = tomllib.loads((root / "Cargo.toml").read_text())
members = workspace["workspace"]["members"]
rows = {}
for line in (root / "ARCHITECTURE.md").read_text().splitlines():
    m = re.match(r"^\| `([a-z0-9-]+)` \| `([^`]+)` \| .* \| ([^|]*) \|$", line)
    if m:
        rows[m.group(1)] = (m.group(2), {d.strip() for d in m.group(3).split(",") if d.strip()})

problems = []
for member in members:
    manifest = tomllib.loads((root / member / "Cargo.toml").read_text())
    name = manifest["package"]["name"]
    pins = set(manifest.get("package", {}).get("metadata", {}).get("cargo-machete", {}).get("ignored", []))
    deps = set(manifest.get("dependencies", {})) - pins
    if name not in rows:
        problems.append(f"ARCHITECTURE.md has no row for `{name}` ({member})")
        continue
    path, listed = rows.pop(name)
    if path != member:
        problems.append(f"`{name}`: ARCHITECTURE.md says path `{path}`, the workspace says `{member}`")
    if listed != deps:
        missing = ", ".join(sorted(deps - listed)) or "-"
        extra = ", ".join(sorted(listed - deps)) or "-"
        problems.append(f"`{name}` depends on: not listed: {missing}; listed but not a dependency: {extra}")
for name in rows:
    problems.append(f"ARCHITECTURE.md lists `{name}`, which is not a workspace member")

for p in problems:
    print(f"ARCHITECTURE.md: {p}", file=sys.stderr)
sys.exit(1 if problems else 0)
