"""Run inside the LeRobot venv (.venv-lerobot): load a LeRobot dataset with LeRobot's own
reader (``LeRobotDataset``) and dump what it returns, for the tests to compare in the project's
venv. Usage: python lerobot_reader.py ROOT OUT.npz

OUT.npz holds, over every frame in index order: each non-image feature (float32 / int64), the
task text, and each camera's frames as uint8 [N, H, W, 3]; plus the reader's episode count and
its metadata's fps.
"""

import json
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main(root: str, out: str) -> None:
    ds = LeRobotDataset("local/oxe_export", root=root)
    cams = list(ds.meta.camera_keys)
    cols: dict[str, list] = {}
    for i in range(len(ds)):
        item = ds[i]
        for key, value in item.items():
            if key in cams:
                value = (value.numpy() * 255.0).round().clip(0, 255).astype(np.uint8)
                value = value.transpose(1, 2, 0)
            elif key == "task":
                value = np.str_(value)
            elif hasattr(value, "numpy"):
                value = value.numpy()
            else:
                continue
            cols.setdefault(key, []).append(value)
    arrays = {k.replace("/", "|"): np.stack(v) for k, v in cols.items()}
    meta = {
        "num_episodes": ds.num_episodes,
        "num_frames": ds.num_frames,
        "fps": ds.fps,
        "camera_keys": cams,
        "features": list(ds.features),
    }
    np.savez(out, **arrays, __meta__=np.str_(json.dumps(meta)))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
