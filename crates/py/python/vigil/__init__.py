"""vigil from Python: deployment-time reliability for learned robot policies.

- :class:`StacDetector` watches a generative policy: call ``observe(chunks)`` with each inference
  step's ``[B, h, A]`` float32 batch of sampled action chunks; it returns a :class:`Verdict`
  (``score, cumulative, alarm = verdict``). ``reset()`` between episodes.
- :func:`calibrate` makes a :class:`Calibration` (a conformal threshold) from successful episodes,
  each a list of per-step batches; :meth:`Calibration.load` reads the JSON of ``vigil monitor calibrate``.
- The other policy-free scores (``output-variance``, ``temporal-min``, ``rnd``, ``elapsed-time``, and
  STAC again): :class:`Episode` (an episode's samples, executed chunks and observation windows, or
  :func:`read_rollouts` of a recorded dataset), :class:`Scorer` (per-step and cumulative scores,
  ``calibrate``) and :class:`Detector` (any of them streaming, equal step for step to the Scorer).
- :class:`VlmMonitor` is the VLM task-progress monitor over the CLI's backends (OpenAI-compatible or
  Anthropic; the key from ``VIGIL_VLM_API_KEY`` / ``OPENAI_API_KEY`` / ``ANTHROPIC_API_KEY``), and
  :class:`Sentinel` runs STAC OR the VLM in one loop (:class:`JointCalibration` for the joint threshold).
- :mod:`vigil.envs` holds PushT as a gymnasium env, registered as ``vigil/PushT-v0`` when gymnasium is
  installed (``import vigil`` is enough, as ``import gym_pusht`` is for gym-pusht).
- :mod:`vigil.data` opens vigil / LeRobot datasets (v2.1 and v3.0 layouts) as numpy arrays and as a
  map-style dataset.

Errors are Python exceptions whose message is the Rust error's (file, field, value): ``ValueError``
for bad arguments, ``OSError`` / ``FileNotFoundError`` for files, ``RuntimeError`` for misuse.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._vigil import (
    Calibration,
    Detector,
    Episode,
    JointCalibration,
    Scorer,
    Sentinel,
    SentinelVerdict,
    StacDetector,
    Verdict,
    VlmMonitor,
    __version__,
    calibrate,
    read_rollouts,
)

__all__ = [
    "Calibration",
    "Detector",
    "Episode",
    "JointCalibration",
    "Scorer",
    "Sentinel",
    "SentinelVerdict",
    "StacDetector",
    "Verdict",
    "VlmMonitor",
    "__version__",
    "calibrate",
    "data",
    "envs",
    "read_rollouts",
]


def _register_gymnasium_envs() -> None:
    try:
        import gymnasium
    except ImportError:
        return
    if "vigil/PushT-v0" in gymnasium.registry:
        return
    gymnasium.register(
        id="vigil/PushT-v0",
        entry_point="vigil.envs:PushT",
        vector_entry_point="vigil.envs:PushTVectorEnv",
        max_episode_steps=300,
        kwargs={"obs_type": "state"},
    )


_register_gymnasium_envs()


def __getattr__(name: str) -> Any:
    # `vigil.envs` imports gymnasium, `vigil.data` json: load them when first used.
    if name in ("envs", "data"):
        return importlib.import_module(f"vigil.{name}")
    raise AttributeError(f"module 'vigil' has no attribute {name!r}")
