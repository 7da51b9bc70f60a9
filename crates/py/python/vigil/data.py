"""vigil datasets (the LeRobot v2.1 and v3.0 layouts of ``vigil collect`` / ``vigil rollout``) as
numpy arrays and as a map-style dataset.

    ds = vigil.data.Dataset("runs/pusht-demos")
    len(ds)                     # frames over all episodes
    ds[0]                       # {"observation.state": array([...], float32), "action": ..., "task": "..."}
    ds.episode(3)               # one episode's columns, [frames, *shape] each
    ds.arrays()["action"]       # every frame's action, [total_frames, 2]

``ds[i]`` is a dict of numpy values, so ``torch.utils.data.DataLoader(ds, batch_size=...)`` collates
it into tensors with its default collate function. Columns of per-frame shape ``[1]`` (``timestamp``,
``frame_index``, ``episode_index``, ``index``, ``task_index``, rewards, flags) come out as scalars per
frame (shape ``[frames]`` for a whole episode), as LeRobot's own dataset gives them. String columns
are lists of ``str``; image columns lists of PNG ``bytes``.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from ._vigil import DatasetReader

__all__ = ["Dataset"]


def _squeeze(columns: dict[str, Any], features: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in columns.items():
        shape = features.get(name, {}).get("shape")
        if isinstance(value, np.ndarray) and shape == [1] and value.ndim == 2:
            value = value[:, 0]
        out[name] = value
    return out


class Dataset:
    """A vigil / LeRobot dataset directory, map-style over its frames (see the module docs).

    ``columns`` limits what is read (default: every column). The whole dataset is read into memory
    on the first ``ds[i]`` or ``arrays()`` (PushT datasets are small); ``episode(i)`` reads one file.
    Raises ``FileNotFoundError`` / ``OSError`` / ``ValueError`` naming the file and field.
    """

    def __init__(self, root: str | os.PathLike[str], columns: list[str] | None = None) -> None:
        self._reader = DatasetReader(root)
        self.root = self._reader.root
        self.version: str = self._reader.version
        self.info: dict[str, Any] = json.loads(self._reader.info_json())
        self.episodes: list[dict[str, Any]] = json.loads(self._reader.episodes_json())
        self.tasks: dict[int, str] = dict(self._reader.tasks())
        self.fps: int = int(self.info["fps"])
        self.features: dict[str, Any] = self.info["features"]
        self.columns = columns
        lengths = np.array([e["length"] for e in self.episodes], dtype=np.int64)
        ends = np.cumsum(lengths)
        #: LeRobot's ``episode_data_index``: episode ``e`` holds frames ``from[e]:to[e]``.
        self.episode_data_index = {"from": ends - lengths, "to": ends}
        self._arrays: dict[str, Any] | None = None

    @property
    def num_episodes(self) -> int:
        """The number of episodes."""
        return self._reader.num_episodes

    @property
    def num_frames(self) -> int:
        """The number of frames over all episodes."""
        return int(self.episode_data_index["to"][-1]) if self.episodes else 0

    def episode(self, index: int) -> dict[str, Any]:
        """Episode ``index``'s columns, each ``[frames, *shape]`` (scalars ``[frames]``)."""
        if not 0 <= index < self.num_episodes:
            raise IndexError(f"episode {index} out of range (len {self.num_episodes})")
        columns = _squeeze(self._reader.read_episode(index), self.features)
        if self.columns is not None:
            missing = [c for c in self.columns if c not in columns]
            if missing:
                raise ValueError(f"columns: episode {index} has no column(s) {missing}")
            columns = {c: columns[c] for c in self.columns}
        return columns

    def arrays(self) -> dict[str, Any]:
        """Every frame's columns, concatenated in episode order (read once, then cached)."""
        if self._arrays is None:
            self._arrays = _squeeze(self._reader.read_columns(self.columns), self.features)
        return self._arrays

    def __len__(self) -> int:
        return self.num_frames

    def __getitem__(self, index: int) -> dict[str, Any]:
        n = len(self)
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"index: expected an int, got {type(index).__name__}")
        i = int(index) + n if index < 0 else int(index)
        if not 0 <= i < n:
            raise IndexError(f"frame {index} out of range (len {n})")
        item = {name: values[i] for name, values in self.arrays().items()}
        if "task_index" in item:
            item["task"] = self.tasks.get(int(item["task_index"]), "")
        return item

    def __repr__(self) -> str:
        return (
            f"vigil.data.Dataset({str(self.root)!r}, version={self.version!r}, "
            f"episodes={self.num_episodes}, frames={self.num_frames})"
        )
