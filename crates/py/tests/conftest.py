"""Shared fixtures: paths to the repository's committed test data."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture
def repo() -> Path:
    return REPO


@pytest.fixture
def rollouts(repo: Path) -> Path:
    """A v2.1 rollout dataset of 4 PushT episodes with 8 sampled chunks [8, 16, 2] per inference step."""
    return repo / "crates" / "monitor" / "tests" / "fixtures" / "rollouts" / "id"


@pytest.fixture
def stac_calibration(repo: Path) -> Path:
    """`vigil monitor calibrate`'s stac-mmd calibration of the shipped PushT policy (50 episodes)."""
    return repo / "results" / "sentinel-pusht" / "calibration" / "stac-mmd.json"
