#!/usr/bin/env python
r"""Make an (unlabelled) embodied dataset JSON from a TUM-style RGB-D folder with a poses file.

    python tools/convert_rgbd_folder.py path/to/rgbd_dataset_freiburg1_room --output datasets/robot/room.json \
        --intrinsics 517.3 516.5 318.6 255.3 --depth-scale 5000

The JSON refers to the original image files (relative paths); nothing is copied.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from detic_memory.data.converters.rgbd_folder import convert_rgbd_folder  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder")
    p.add_argument("--output", required=True, help="JSON file to write")
    p.add_argument("--intrinsics", type=float, nargs=4, required=True, metavar=("FX", "FY", "CX", "CY"))
    p.add_argument("--depth-scale", type=float, default=5000.0, help="depth units per metre (TUM: 5000)")
    p.add_argument("--poses", default="groundtruth.txt", help="'timestamp tx ty tz qx qy qz qw' file in the folder")
    p.add_argument("--scene-id", default=None)
    p.add_argument("--frames-per-episode", type=int, default=20)
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--max-dt", type=float, default=0.02, help="seconds allowed between matched timestamps")
    p.add_argument("--world-up", choices=["z", "y", "-y"], default="z")
    p.add_argument("--camera", choices=["opencv", "opengl"], default="opencv")
    args = p.parse_args(argv)
    stats = convert_rgbd_folder(args.folder, args.output, args.intrinsics, args.depth_scale, args.poses,
                                scene_id=args.scene_id, frames_per_episode=args.frames_per_episode,
                                stride=args.stride, max_dt=args.max_dt, world_up=args.world_up, camera=args.camera)
    print(json.dumps(stats))
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
