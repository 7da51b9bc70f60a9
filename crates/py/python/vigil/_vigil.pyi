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
    episodes: Sequence[Sequence[_F32] | _F32],
    score: str = "stac-mmd",
    delta: float = 0.05,
    *,
    execution_horizon: int = 8,
    rule: str = "conformal",
    dims: Sequence[int] | None = None,
    path: _Path | None = None,
) -> Calibration:
    """A STAC calibration from successful episodes, each a sequence of ``[B, h, A]`` float32 batches."""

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
