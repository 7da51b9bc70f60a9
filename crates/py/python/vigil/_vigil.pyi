"""Type stubs of the native module (Rust, PyO3): see crates/py/src and docs/python.md."""

import os
from pathlib import Path
from collections.abc import Iterator, Sequence
from typing import Any, final

import numpy as np
import numpy.typing as npt

__version__: str

_Path = str | os.PathLike[str]
_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]

@final
class Calibration:
    """A calibrated STAC threshold with its provenance (the JSON file of ``vigil monitor calibrate``)."""

    @staticmethod
    def load(path: _Path) -> Calibration:
        """Reads and checks a calibration file (FileNotFoundError / OSError / ValueError naming it)."""
    def save(self, path: _Path) -> None:
        """Writes the calibration as JSON, atomically."""
    @property
    def score_name(self) -> str:
        """The score's name, e.g. ``"stac-mmd"``."""
    @property
    def threshold(self) -> float:
        """Alarm when the cumulative score exceeds it (strictly)."""
    @property
    def delta(self) -> float:
        """The miscoverage level (false-positive bound of the conformal rule)."""
    @property
    def rule(self) -> str:
        """``"conformal"`` or ``"plain"``."""
    @property
    def episodes(self) -> int:
        """The number of calibration episodes."""
    @property
    def scores(self) -> list[float]:
        """Each calibration episode's final cumulative score."""
    def config_json(self) -> str:
        """The score's config as JSON text."""

@final
class Verdict:
    """The detector's conclusion at one inference step; unpacks as ``score, cumulative, alarm``."""

    @property
    def step(self) -> int:
        """The inference step within the episode, from 0."""
    @property
    def score(self) -> float | None:
        """The STAC distance to the previous batch; None at step 0."""
    @property
    def cumulative(self) -> float:
        """The episode's running sum of distances."""
    @property
    def alarm(self) -> bool:
        """Whether the cumulative score has exceeded the threshold (latched until ``reset``)."""
    @property
    def first_alarm_step(self) -> int | None:
        """The first step at which it exceeded the threshold."""
    def __iter__(self) -> Iterator[Any]:
        """``(score, cumulative, alarm)``."""

@final
class StacDetector:
    """The streaming STAC detector: ``observe`` each inference step's ``[B, h, A]`` batch."""

    def __init__(self, calibration: Calibration | _Path) -> None:
        """From a STAC calibration (ValueError for a calibration of another score)."""
    @staticmethod
    def from_config(
        *,
        horizon: int,
        execution_horizon: int,
        action_dim: int,
        score: str = "stac-mmd",
        threshold: float = ...,
        dims: Sequence[int] | None = None,
    ) -> StacDetector:
        """A detector without a calibration file (threshold: never alarm)."""
    def observe(self, chunks: _F32) -> Verdict:
        """Scores a float32 C-contiguous ``[B, h, A]`` batch (GIL released; ValueError on bad input)."""
    def reset(self) -> None:
        """Starts a new episode."""
    @property
    def threshold(self) -> float: ...
    @property
    def cumulative(self) -> float: ...
    @property
    def horizon(self) -> int: ...
    @property
    def execution_horizon(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def statistic(self) -> str: ...
    @property
    def calibration(self) -> Calibration | None: ...

def calibrate(
    episodes: Sequence[Sequence[_F32] | _F32] | Sequence[Episode],
    score: str = "stac-mmd",
    delta: float = 0.05,
    *,
    execution_horizon: int = 8,
    rule: str = "conformal",
    dims: Sequence[int] | None = None,
    path: _Path | None = None,
) -> Calibration:
    """A STAC calibration from successful episodes, each a sequence of ``[B, h, A]`` float32 batches;
    with ``Episode``s or another score, ``Scorer(score, dims=dims).calibrate(...)``."""

@final
class Episode:
    """One episode's inference steps as the scores read them (samples, executed chunks, windows)."""

    def __init__(
        self,
        samples: _F32,
        *,
        executed: _F32 | None = None,
        obs_windows: _F32 | None = None,
        execution_horizon: int = 8,
        success: bool = True,
        env_steps: Sequence[int] | None = None,
        seed: int | None = None,
        control_period_secs: float = 0.1,
    ) -> None:
        """``samples`` ``[T, B, h, A]``, ``executed`` ``[T, h, A]`` (default: each step's first sample),
        ``obs_windows`` ``[T, W]``; float32, C-contiguous, finite (ValueError naming the argument)."""
    @property
    def steps(self) -> int: ...
    @property
    def batch(self) -> int: ...
    @property
    def horizon(self) -> int: ...
    @property
    def execution_horizon(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def success(self) -> bool: ...
    @property
    def seed(self) -> int | None: ...
    @property
    def env_steps(self) -> list[int]: ...
    @property
    def source(self) -> tuple[str, int]:
        """The dataset it was read from and its index there (``"<python>"`` for one made here)."""

def read_rollouts(path: _Path) -> list[Episode]:
    """Every episode of a rollout dataset (``vigil rollout pusht --out DIR``)."""

@final
class Scorer:
    """A policy-free score over episodes: ``stac-mmd`` / ``stac-fkl`` / ``stac-rkl`` /
    ``output-variance`` / ``temporal-min`` / ``rnd`` / ``elapsed-time``."""

    def __init__(
        self,
        score: str = "stac-mmd",
        *,
        dims: Sequence[int] | None = None,
        batch_limit: int | None = None,
        seed: int = 0,
    ) -> None: ...
    @staticmethod
    def from_calibration(calibration: Calibration) -> Scorer:
        """The scorer a calibration describes (with what it fitted, e.g. rnd's predictor)."""
    @property
    def score_name(self) -> str: ...
    def step_scores(self, episode: Episode) -> _F64:
        """``[T]`` float64, NaN where undefined (the first step of a temporal score)."""
    def cumulative(self, episode: Episode) -> _F64:
        """``[T]`` float64 running sum."""
    def calibrate(
        self,
        episodes: Sequence[Episode],
        delta: float = 0.05,
        *,
        rule: str = "conformal",
        path: _Path | None = None,
    ) -> Calibration:
        """A conformal threshold on each successful episode's maximum cumulative score."""

@final
class Detector:
    """Any policy-free score streaming; verdicts equal ``Scorer`` step for step."""

    def __init__(self, calibration: Calibration | _Path, *, execution_horizon: int | None = None) -> None:
        """``execution_horizon`` is needed unless the calibration is a STAC one."""
    def observe(
        self,
        samples: _F32,
        executed: _F32 | None = None,
        obs_window: _F32 | None = None,
        *,
        env_step: int | None = None,
    ) -> Verdict:
        """``samples`` ``[B, h, A]``; ``executed`` ``[h, A]``; ``obs_window`` 1-D (float32)."""
    def reset(self, seed: int | None = None) -> None: ...
    @property
    def score_name(self) -> str: ...
    @property
    def threshold(self) -> float: ...
    @property
    def cumulative(self) -> float: ...
    @property
    def steps(self) -> int: ...
    @property
    def calibration(self) -> Calibration: ...

_Frame = npt.NDArray[np.uint8] | bytes

@final
class VlmMonitor:
    """The VLM task-progress monitor: frames in, verdicts (dicts) out, queries on worker threads."""

    def __init__(
        self,
        config: _Path | None = None,
        *,
        backend: str | None = None,
        base_url: str | None = None,
        model: str | None = None,
        templates: Sequence[str] | None = None,
        task: str | None = None,
        time_limit_secs: float | None = None,
        every_inference_steps: int | None = None,
        every_secs: float | None = None,
        at_fractions: Sequence[float] | None = None,
        end_query: bool | None = None,
        frame_stride: int | None = None,
        max_requests: int | None = None,
        timeout_secs: float | None = None,
        unparseable_as_failure: bool = False,
        control_period_secs: float = 0.1,
    ) -> None:
        """``config``: a TOML file with ``[backend]`` / ``[monitor]``; the keywords override it."""
    def observe(
        self, frame: _Frame, *, env_step: int | None = None, elapsed_secs: float | None = None
    ) -> list[dict[str, Any]]:
        """A uint8 ``[H, W, 3|4]`` frame or PNG bytes; returns the verdicts completed since last call."""
    def poll(self) -> list[dict[str, Any]]: ...
    def finish(self) -> list[dict[str, Any]]:
        """Issues the end-of-episode query; returns what has completed."""
    def wait(self, timeout_secs: float = 60.0) -> list[dict[str, Any]]: ...
    def reset(self) -> None: ...
    @property
    def model_name(self) -> str: ...
    @property
    def faults(self) -> int: ...
    @property
    def skipped_queries(self) -> int: ...
    @property
    def in_flight(self) -> int: ...
    def describe(self) -> dict[str, Any]:
        """Model, backend settings (no key) and monitor settings."""

@final
class JointCalibration:
    """A joint STAC + VLM calibration (one conformal threshold for the combination)."""

    @staticmethod
    def load(path: _Path) -> JointCalibration: ...
    @property
    def delta(self) -> float: ...
    @property
    def stac_threshold(self) -> float: ...
    @property
    def vlm_false_alarms(self) -> int: ...
    @property
    def stac(self) -> Calibration: ...
    def vlm(self) -> dict[str, Any]: ...

@final
class SentinelVerdict:
    """STAC's verdict, the VLM verdicts that arrived, and the episode's first alarm so far."""

    @property
    def stac(self) -> Verdict: ...
    @property
    def vlm(self) -> list[dict[str, Any]]: ...
    @property
    def alarm(self) -> str | None:
        """``"stac"``, ``"vlm"`` or None."""
    @property
    def alarm_step(self) -> int | None: ...

@final
class Sentinel:
    """STAC every inference step OR the VLM on its schedule."""

    def __init__(
        self, stac: StacDetector | Calibration | _Path, vlm: VlmMonitor | None = None
    ) -> None:
        """The VlmMonitor is moved into the Sentinel (using it afterwards raises RuntimeError)."""
    @staticmethod
    def joint(calibration: JointCalibration | _Path, vlm: VlmMonitor | None = None) -> Sentinel: ...
    def observe(
        self,
        chunks: _F32,
        frame: _Frame | None = None,
        *,
        env_step: int | None = None,
        elapsed_secs: float | None = None,
    ) -> SentinelVerdict: ...
    def finish(self) -> list[dict[str, Any]]: ...
    def wait(self, timeout_secs: float = 60.0) -> list[dict[str, Any]]: ...
    def reset(self) -> None: ...
    @property
    def alarm(self) -> tuple[str, int] | None: ...
    @property
    def threshold(self) -> float: ...
    @property
    def has_vlm(self) -> bool: ...

@final
class PushTBatch:
    """``num_envs`` PushT simulators stepped in one call (the engine of ``vigil.envs``)."""

    def __init__(
        self, num_envs: int, *, max_episode_steps: int | None = None, variation: str = "default"
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    def reset_to_state(self, index: int, state: Sequence[float], variation_seed: int) -> _F64: ...
    def reset_seeded(self, index: int, seed: int) -> _F64: ...
    @staticmethod
    def sample_reset_state(seed: int) -> list[float]: ...
    def step(
        self,
        actions: npt.NDArray[np.float32] | _F64,
        reset_mask: Sequence[bool] | None = None,
        reset_states: Sequence[Sequence[float]] | None = None,
        variation_seeds: Sequence[int] | None = None,
    ) -> tuple[_F64, _F64, npt.NDArray[np.bool_], npt.NDArray[np.bool_], _F64]:
        """``(states [N, 5], rewards, terminated, truncated, info [N, 6])``."""
    def states(self) -> _F64: ...
    def keypoints(self) -> _F64: ...
    def render(self, index: int, size: int, show_action: bool = False) -> npt.NDArray[np.uint8]: ...
    def render_all(self, size: int) -> npt.NDArray[np.uint8]: ...
    def goal_pose(self, index: int) -> list[float]: ...
    @staticmethod
    def default_goal_pose() -> list[float]: ...

@final
class DatasetReader:
    """A vigil / LeRobot dataset (v2.1 or v3.0 layout) read into numpy arrays."""

    def __init__(self, path: _Path) -> None: ...
    @property
    def version(self) -> str: ...
    @property
    def num_episodes(self) -> int: ...
    @property
    def root(self) -> Path: ...
    def info_json(self) -> str: ...
    def episodes_json(self) -> str: ...
    def tasks(self) -> list[tuple[int, str]]: ...
    def read_episode(self, index: int) -> dict[str, Any]: ...
    def read_columns(self, names: Sequence[str] | None = None) -> dict[str, Any]: ...
