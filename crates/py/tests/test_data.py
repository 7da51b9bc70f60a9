"""vigil.data.Dataset: vigil / LeRobot datasets as numpy arrays and a map-style dataset."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from vigil.data import Dataset


def test_rollout_dataset_as_numpy(rollouts: Path) -> None:
    ds = Dataset(rollouts)
    assert ds.version == "v2.1" and ds.num_episodes == 4 and ds.fps == 10
    assert len(ds) == ds.info["total_frames"] == 87
    lengths = [e["length"] for e in ds.episodes]
    assert ds.episodes[0]["seed"] == 100000 and ds.episodes[0]["success"] is True
    np.testing.assert_array_equal(ds.episode_data_index["to"] - ds.episode_data_index["from"], lengths)
    ep = ds.episode(1)
    assert ep["action.samples"].shape == (lengths[1], 8, 16, 2)
    assert ep["action.samples"].dtype == np.float32
    assert ep["observation.window"].shape == (lengths[1], 2, 20)
    # Per-frame scalars come out as [frames], as LeRobot gives them.
    assert ep["frame_index"].shape == (lengths[1],) and ep["frame_index"].dtype == np.int64
    np.testing.assert_array_equal(ep["frame_index"], np.arange(lengths[1]))
    assert ep["next.success"].dtype == np.bool_
    arrays = ds.arrays()
    joined = np.concatenate([ds.episode(e)["action.chunk"] for e in range(4)])
    np.testing.assert_array_equal(arrays["action.chunk"], joined)
    np.testing.assert_array_equal(arrays["index"], np.arange(87))


def test_map_style_items(rollouts: Path) -> None:
    ds = Dataset(rollouts)
    first = ds.episode_data_index["from"][2]
    item = ds[int(first) + 1]
    assert item["episode_index"] == 2 and item["frame_index"] == 1
    assert item["action.samples"].shape == (8, 16, 2)
    assert item["task"] == "Push the T-shaped block onto the T-shaped target."
    np.testing.assert_array_equal(ds[-1]["index"], 86)
    with pytest.raises(IndexError, match="frame 87 out of range"):
        ds[87]
    with pytest.raises(IndexError, match="episode 4 out of range"):
        ds.episode(4)
    only = Dataset(rollouts, columns=["action.chunk", "episode_index"])
    assert set(only[0]) == {"action.chunk", "episode_index"}


def test_lerobot_v30_layout_with_images(repo: Path) -> None:
    ds = Dataset(repo / "crates" / "data" / "tests" / "fixtures" / "lerobot_v30_tiny")
    assert ds.version == "v3.0" and ds.num_episodes == 3 and len(ds) == 15
    ep = ds.episode(0)
    assert ep["action.samples"].shape[1:] == (3, 4, 2)
    images = ep["observation.image"]
    assert isinstance(images, list) and images[0][:8] == b"\x89PNG\r\n\x1a\n"
    assert ds[0]["observation.state"].shape == (2,)


def test_missing_and_broken_datasets(tmp_path: Path, rollouts: Path) -> None:
    missing = tmp_path / "none"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        Dataset(missing)
    copy = tmp_path / "copy"
    shutil.copytree(rollouts, copy)
    (copy / "meta" / "info.json").write_text("{not json")
    with pytest.raises(ValueError, match=str(copy / "meta" / "info.json")):
        Dataset(copy)
    shutil.rmtree(copy)
    shutil.copytree(rollouts, copy)
    (copy / "data" / "chunk-000" / "episode_000002.parquet").unlink()
    ds = Dataset(copy)
    with pytest.raises((FileNotFoundError, OSError), match="episode_000002.parquet"):
        ds.episode(2)
    with pytest.raises(ValueError, match="has no column"):
        Dataset(rollouts, columns=["nope"]).arrays()
