"""Checks vigil's datasets against LeRobot's own client (lerobot==0.4.4), offline.

  read DIR DUMP   Opens the vigil-written dataset DIR with LeRobotDataset(repo_id, root=DIR), iterates every
                  frame and compares every value with DUMP (`vigil dataset dump DIR`: vigil's reader). Images:
                  the PNG bytes in the parquet file must hash to vigil's sha256 and decode to LeRobot's tensor.
  write SRC OUT   Reads the vigil dataset SRC through LeRobot and writes it again at OUT with LeRobot's own
                  LeRobotDataset.create + add_frame + save_episode (no images), for vigil to read and train on.

Prints one JSON line with what was checked; exits non-zero on the first mismatch.
"""

import hashlib
import io
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from PIL import Image


def fail(message: str) -> None:
    print(f"MISMATCH: {message}", file=sys.stderr)
    sys.exit(1)


def read(root: Path, dump_path: Path) -> None:
    dump = {}
    with open(dump_path) as f:
        for line in f:
            episode = json.loads(line)
            dump[episode["episode_index"]] = episode
    ds = LeRobotDataset("local/vigil", root=root)
    features = ds.meta.features
    image_keys = [k for k, v in features.items() if v["dtype"] == "image"]
    # The PNG bytes as stored, by (episode, frame), straight from the parquet files.
    stored = {}
    if image_keys:
        for path in sorted((root / "data").glob("*/*.parquet")):
            table = pq.read_table(path, columns=["episode_index", "frame_index", *image_keys]).to_pylist()
            for row in table:
                for key in image_keys:
                    stored[(key, row["episode_index"], row["frame_index"])] = row[key]["bytes"]
    if len(ds) != sum(e["length"] for e in dump.values()):
        fail(f"LeRobot sees {len(ds)} frames, vigil {sum(e['length'] for e in dump.values())}")
    compared = 0
    for i in range(len(ds)):
        item = ds[i]
        ep = int(item["episode_index"])
        frame = int(item["frame_index"])
        expected = dump[ep]
        if item["task"] != expected["tasks"][0]:
            fail(f"frame {i}: task {item['task']!r} vs {expected['tasks'][0]!r}")
        for name, values in expected["columns"].items():
            if name not in item or features.get(name, {}).get("dtype") == "string":
                continue
            per = int(np.prod(features[name]["shape"]))
            want = np.array(values[frame * per : (frame + 1) * per])
            got = item[name].numpy().reshape(-1)
            if got.dtype == np.bool_ or want.dtype == np.bool_:
                same = np.array_equal(got.astype(bool), want.astype(bool))
            else:
                same = np.array_equal(got.astype(np.float64), want.astype(got.dtype).astype(np.float64))
            if not same:
                fail(f"episode {ep} frame {frame} {name}: LeRobot {got[:6]} vs vigil {want[:6]}")
            compared += per
        for key in image_keys:
            png = stored[(key, ep, frame)]
            if hashlib.sha256(png).hexdigest() != expected["images"][key][frame]:
                fail(f"episode {ep} frame {frame} {key}: stored PNG differs from vigil's")
            pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float32) / 255.0
            tensor = item[key]
            if not torch.equal(tensor, torch.from_numpy(pixels).permute(2, 0, 1)):
                fail(f"episode {ep} frame {frame} {key}: LeRobot's image tensor differs from the PNG")
            compared += pixels.size
    print(json.dumps({"dataset": str(root), "frames": len(ds), "episodes": ds.meta.total_episodes,
                      "values_compared": compared, "image_keys": image_keys,
                      "features": sorted(features)}))


def write(src: Path, out: Path) -> None:
    source = LeRobotDataset("local/vigil-src", root=src)
    keep = {k: v for k, v in source.meta.features.items()
            if v["dtype"] not in ("image", "video")
            and k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")}
    features = {k: {"dtype": v["dtype"], "shape": tuple(v["shape"]), "names": v.get("names")} for k, v in keep.items()}
    ds = LeRobotDataset.create("local/lerobot-written", fps=source.fps, root=out, robot_type="pusht",
                               features=features, use_videos=False)
    current = None
    frames = 0
    for i in range(len(source)):
        item = source[i]
        ep = int(item["episode_index"])
        if current is not None and ep != current:
            ds.save_episode()
        current = ep
        frame = {k: item[k].numpy().astype(features[k]["dtype"]).reshape(features[k]["shape"]) for k in keep}
        frame["task"] = item["task"]
        ds.add_frame(frame)
        frames += 1
    ds.save_episode()
    ds.finalize()
    print(json.dumps({"written": str(out), "episodes": ds.meta.total_episodes, "frames": frames,
                      "features": sorted(features)}))


if __name__ == "__main__":
    command = sys.argv[1]
    if command == "read":
        read(Path(sys.argv[2]), Path(sys.argv[3]))
    elif command == "write":
        write(Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        fail(f"unknown command {command!r}")
