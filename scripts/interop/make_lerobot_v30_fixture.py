"""Writes crates/data/tests/fixtures/lerobot_v30_tiny/ with LeRobot's own writer (lerobot==0.4.4).

Run by scripts/interop/lerobot.sh in its venv (LeRobot pulls PyTorch, so CI does not run this; the fixture it
writes is committed and read by crates/data/tests/lerobot_v30.rs). Every value is a simple function of
(episode, frame) so that the Rust test can check them all:

  observation.state  float32 (2,)       [10 * episode + frame, 0.5 * frame]
  action             float32 (2,)       [0.25 * frame, -episode]
  action.samples     float32 (3, 4, 2)  element k = 1000 * episode + 100 * frame + k
  observation.image  image (4, 4, 3)    pixel (x, y) = [40 * episode + 10 * frame, 60 * x + 10 * y, 255 - 20 * frame] % 256
  next.done          bool (1,)          last frame
  task               episode 1 is "Leave the block where it is.", others "Push the block."
  lengths            [6, 4, 5]
"""

import shutil
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

LENGTHS = [6, 4, 5]


def image(episode: int, frame: int) -> np.ndarray:
    img = np.zeros((4, 4, 3), dtype=np.uint8)
    for y in range(4):
        for x in range(4):
            img[y, x] = [
                (40 * episode + 10 * frame) % 256,
                (60 * x + 10 * y) % 256,
                (255 - 20 * frame) % 256,
            ]
    return img


def main(out: Path) -> None:
    shutil.rmtree(out, ignore_errors=True)
    features = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": {"motors": ["motor_0", "motor_1"]}},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "action.samples": {"dtype": "float32", "shape": (3, 4, 2), "names": None},
        "observation.image": {"dtype": "image", "shape": (4, 4, 3), "names": ["height", "width", "channel"]},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create(
        "local/lerobot-v30-tiny", fps=10, root=out, robot_type="vigil-fixture", features=features, use_videos=False
    )
    for episode, length in enumerate(LENGTHS):
        task = "Leave the block where it is." if episode == 1 else "Push the block."
        for frame in range(length):
            ds.add_frame(
                {
                    "observation.state": np.array([10 * episode + frame, 0.5 * frame], dtype=np.float32),
                    "action": np.array([0.25 * frame, -episode], dtype=np.float32),
                    "action.samples": (1000 * episode + 100 * frame + np.arange(24, dtype=np.float32)).reshape(3, 4, 2),
                    "observation.image": image(episode, frame),
                    "next.done": np.array([frame == length - 1]),
                    "task": task,
                }
            )
        ds.save_episode()
    ds.finalize()
    # LeRobot leaves the PNGs it encoded under images/ only while recording; nothing else is needed.
    shutil.rmtree(out / "images", ignore_errors=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
