"""Load an exported dataset with LeRobot's own LeRobotDataset (a manual check; run it in a separate environment).

The lerobot package pins torch < 2.11, so it cannot live in this project's .venv:

    python3 -m venv /tmp/lrvenv && /tmp/lrvenv/bin/pip install "lerobot==0.4.4"
    .venv/bin/dpaftg export lerobot runs/demos --out /tmp/ds
    /tmp/lrvenv/bin/python tools/check_lerobot_load.py /tmp/ds

video_backend="pyav": torchcodec needs the system's FFmpeg libraries, which PyAV's wheel does not.
"""

import sys

from lerobot.datasets.lerobot_dataset import LeRobotDataset

ds = LeRobotDataset("local/dpaftg_check", root=sys.argv[1], video_backend="pyav")
print("len", len(ds), "episodes", ds.num_episodes, "fps", ds.fps)
print("features", list(ds.features))
item = ds[0]
for k, v in item.items():
    print(k, getattr(v, "shape", v) if not isinstance(v, str) else v)
item = ds[len(ds) - 1]
print("ep", int(item["episode_index"]), "frame", int(item["frame_index"]), "ts", float(item["timestamp"]))
img = item[next(k for k in ds.features if k.startswith("observation.images."))]
print("img", img.shape, img.dtype, float(img.min()), float(img.max()))
print("stats keys", list(ds.meta.stats["observation.state"]))
print("task", item["task"])
cam = next(k for k in ds.features if k.startswith("observation.images."))
ds2 = LeRobotDataset("local/dpaftg_check", root=sys.argv[1], video_backend="pyav",
                     delta_timestamps={"action": [0, 1 / 60, 2 / 60], cam: [-0.1, 0]})
it = ds2[10]
print("delta action", it["action"].shape, "img", it[cam].shape)
