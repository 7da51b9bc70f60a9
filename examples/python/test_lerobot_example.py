"""A few steps of examples/python/lerobot_stac.py (LeRobot's DiffusionPolicy + vigil.StacDetector on
vigil/PushT-v0). Needs LeRobot 0.4.4 and the exported policy, so CI does not run it; by hand:

    .venv-lerobot/bin/python -m pytest -q examples/python/test_lerobot_example.py
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("lerobot")
REPO = Path(__file__).resolve().parents[2]
POLICY = REPO / "target" / "lerobot-pusht-dp"


@pytest.mark.skipif(not POLICY.is_dir(), reason="run `vigil export lerobot --out target/lerobot-pusht-dp` first")
def test_a_few_monitored_steps(tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    subprocess.run(
        [sys.executable, str(REPO / "examples/python/lerobot_stac.py"), "--policy", str(POLICY),
         "--episodes", "1", "--steps", "3", "--batch", "16", "--out", str(out)],
        check=True,
    )
    summary = json.loads(out.read_text())
    rows = summary["episodes"]
    assert [r["variation"] for r in rows] == ["default", "scale-ood"]
    for r in rows:
        assert r["inference_steps"] == 3 and r["env_steps"] == 24
        # Two scored steps of STAC-MMD: a positive, finite running sum.
        assert 0 < r["final_cumulative"] < 1e6
