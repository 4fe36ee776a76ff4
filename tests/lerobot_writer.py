"""Run inside the LeRobot venv (.venv/lerobot): write a small LeRobotDataset with LeRobot's own
writer (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``, then ``finalize``), for
the import tests. Usage: python lerobot_writer.py ROOT OUT.npz [EPISODES] [FRAMES] [SIZE]

The format is the installed LeRobot's: v3.0 with lerobot 0.4.4 (the venv's own), v2.1 with
lerobot 0.3.3 (PYTHONPATH=.venv/lerobot/lerobot03, lerobot_env.write_with_lerobot), whose
``add_frame`` takes the task as an argument and which has no ``finalize``.

The dataset: two video cameras (observation.images.top SIZExSIZE, observation.images.wrist
SIZE/2 square), a 7-D action (the last column a 0/1 gripper, 1 open), an 8-D observation.state, one task string per episode, at 10
fps. OUT.npz holds what was written, over every frame in order: action, observation.state,
episode_index, the task text, and each camera's frames uint8 [N, H, W, 3].
"""

import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION, LeRobotDataset

FPS = 10


def _frame(rng, size: int, t: int, ep: int) -> np.ndarray:
    """A smooth scene (gradient plus a moving square), so video compresses it well."""
    y, x = np.mgrid[0:size, 0:size]
    img = np.stack([x * 255 // size, y * 255 // size, np.full_like(x, 40 * ep % 255)], -1)
    c = 2 + (t * 3) % max(1, size - 8)
    img[c : c + 6, c : c + 6] = rng.integers(0, 255, 3)
    return img.astype(np.uint8)


def main(root: str, out: str, episodes: int = 3, frames: int = 10, size: int = 64) -> None:
    features = {
        "observation.images.top": {
            "dtype": "video",
            "shape": (size, size, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.images.wrist": {
            "dtype": "video",
            "shape": (size // 2, size // 2, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    ds = LeRobotDataset.create("local/lerobot_sample", FPS, features, root=root, use_videos=True)
    rng = np.random.default_rng(0)
    cols: dict[str, list] = {}
    for ep in range(episodes):
        task = f"pick up the block number {ep}"
        for t in range(frames):
            item = {
                "observation.images.top": _frame(rng, size, t, ep),
                "observation.images.wrist": _frame(rng, size // 2, t, ep),
                "observation.state": rng.normal(size=8).astype(np.float32),
                "action": rng.uniform(-1, 1, size=7).astype(np.float32),
            }
            item["action"][6] = float(t < frames // 2)  # the gripper: 1 open, then 0 closed
            for key, value in item.items():
                cols.setdefault(key, []).append(value)
            cols.setdefault("episode_index", []).append(ep)
            cols.setdefault("task", []).append(task)
            if CODEBASE_VERSION == "v2.1":
                ds.add_frame(dict(item), task=task)
            else:
                ds.add_frame({**item, "task": task})
        ds.save_episode()
    if CODEBASE_VERSION != "v2.1":
        ds.finalize()
    np.savez(out, **{k.replace("/", "|"): np.stack(v) for k, v in cols.items()})


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], *(int(a) for a in sys.argv[3:]))
