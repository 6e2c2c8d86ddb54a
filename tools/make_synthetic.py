#!/usr/bin/env python
r"""Render a synthetic embodied split (procedural indoor scenes, RGB-D frames with poses and annotations).

Example (the folder is the split folder that holds annotations.json; `datasets/synthetic/<split>` is what the
builtin dataset names `embodied_synthetic_<split>` look for):

    python tools/make_synthetic.py --output datasets/synthetic/train --split train \
        --scenes 2 --episodes-per-scene 10 --frames-per-episode 20 --size 320x240 --seed 0

With ``--format tum`` each scene's walk is written as a TUM-style RGB-D folder instead (rgb/, depth/, rgb.txt,
depth.txt, groundtruth.txt, intrinsics.txt, and the ground truth as annotations.json), as a robot records it, for
``tools/run_stream.py``: ``--output`` is that folder for one scene, and holds one folder per scene for several:

    python tools/make_synthetic.py --format tum --output recordings/walk --split test \
        --scenes 1 --episodes-per-scene 5 --frames-per-episode 20 --size 320x240 --substeps 4

With ``--format rosbag``, ``rosbag2`` or ``mcap`` each scene's walk is written as a robot's recording instead: a ROS 1
``.bag`` file, a ROS 2 bag folder (sqlite3), or a ROS 2 bag folder with MCAP storage (an ``--output`` ending in
``.mcap``: that standalone MCAP file), with a RealSense camera's topics (``/camera/color/image_raw`` or its
``/compressed``, ``/camera/aligned_depth_to_color/image_raw``, ``/camera/color/camera_info``) and the TF tree
map -> odom -> base_link -> camera_link -> camera_color_optical_frame (``--pose-topic``: also ``/pose`` and
``/odom``); see embodied_bench/synthetic/export_rosbag.py. The ground truth goes inside a bag folder
(annotations.json) or beside a bag file (``walk.bag`` -> ``walk.annotations.json``). ``--output`` is the bag for one
scene, and a folder holding one bag per scene (``<scene>.bag``, ``<scene>/``) for several:

    python tools/make_synthetic.py --format rosbag --output recordings/walk.bag --split test \
        --scenes 1 --episodes-per-scene 5 --frames-per-episode 20 --size 320x240 --substeps 4 \
        --color-encoding png --depth-encoding 16UC1 --rate 10 --pose-topic

``--substeps N`` (TUM and bags) renders the walk smooth, as a robot's recording is: each step of the random path is N
frames (poses interpolated), so consecutive frames overlap; an episode of ``--frames-per-episode`` F frames is then
F / N steps. The object-recall task (``tools/run_stream.py``'s ``recall.json``) needs this: a class counts as
encountered only when it is detected in 5 consecutive frames. Frames whose camera would stand inside an object are
left out of such a walk.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from embodied_bench.synthetic.generate import SPLITS, generate_split, scene_id_for  # noqa: E402

BAG_FORMATS = ("rosbag", "rosbag2", "mcap")


def parse_size(text):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like 640x480, got {text!r}")
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError("--size must be at least 8x8")
    return w, h


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output", required=True, help="split folder to write (annotations.json, rgb/, depth/)")
    p.add_argument("--split", choices=sorted(SPLITS), default="train",
                   help="train/val/test use style A; ood uses style B (other palettes, textures, light, layouts)")
    p.add_argument("--scenes", type=int, default=1)
    p.add_argument("--episodes-per-scene", type=int, default=50)
    p.add_argument("--frames-per-episode", type=int, default=20)
    p.add_argument("--size", type=parse_size, default=(640, 480), help="WxH, default 640x480")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hfov", type=float, default=90.0, help="horizontal field of view, degrees")
    p.add_argument("--camera-height", type=float, default=1.25, help="metres")
    p.add_argument("--workers", type=int, default=1, help="processes (scenes render in parallel)")
    p.add_argument("--no-validate", action="store_true", help="skip validating the written split")
    p.add_argument("--substeps", type=int, default=1,
                   help="--format tum/rosbag/rosbag2/mcap: frames per step of the path (poses interpolated; 1: the "
                        "split's own frames)")
    p.add_argument("--format", choices=["dataset", "tum"] + list(BAG_FORMATS), default="dataset",
                   help="dataset: the project's format (annotations.json over rgb/, depth/); tum: a TUM-style RGB-D "
                        "folder per scene; rosbag / rosbag2 / mcap: a ROS 1 bag, ROS 2 bag or MCAP bag per scene "
                        "(see above)")
    p.add_argument("--rate", type=float, default=None, help="--format tum and bags: frames per second (default 10)")
    p.add_argument("--color-encoding", choices=["raw", "jpeg", "png"], default=None,
                   help="bags: raw (sensor_msgs/Image rgb8, the default) or jpeg / png (CompressedImage on "
                        "/camera/color/image_raw/compressed)")
    p.add_argument("--depth-encoding", choices=["16UC1", "32FC1"], default=None,
                   help="bags: 16UC1 millimetres (the default) or 32FC1 metres")
    p.add_argument("--pose-topic", action="store_true",
                   help="bags: also write /pose (PoseStamped, map) and /odom (Odometry, odom -> base_link)")
    args = p.parse_args(argv)
    if args.substeps < 1:
        p.error(f"--substeps must be >= 1, got {args.substeps}")
    if args.substeps > 1 and args.format == "dataset":
        p.error("--substeps smooths a recorded walk (--format tum, rosbag, rosbag2, mcap); a dataset split keeps its "
                "episodes' frames")
    if args.substeps > 1 and args.frames_per_episode % args.substeps:
        p.error(f"--frames-per-episode {args.frames_per_episode} is not a whole number of steps of --substeps "
                f"{args.substeps} frames")
    if args.rate is not None and args.format == "dataset":
        p.error("--rate is the frame rate of a recording (--format tum, rosbag, rosbag2, mcap)")
    if args.rate is not None and not (args.rate > 0 and args.rate < float("inf")):
        p.error(f"--rate must be a positive number of frames per second, got {args.rate}")
    bag_only = [flag for flag, value in (("--color-encoding", args.color_encoding),
                                         ("--depth-encoding", args.depth_encoding),
                                         ("--pose-topic", args.pose_topic or None)) if value is not None]
    if bag_only and args.format not in BAG_FORMATS:
        p.error(f"{', '.join(bag_only)}: options of a bag (--format rosbag, rosbag2 or mcap), not of "
                f"--format {args.format}")
    if args.format in BAG_FORMATS:
        from embodied_bench.synthetic.export_rosbag import check_output

        if args.scenes > 1 and os.path.splitext(os.path.normpath(args.output))[1] in (".bag", ".mcap"):
            p.error(f"--output {args.output}: {args.scenes} scenes are written as one bag each into the folder "
                    "--output; give a folder's name")

        try:
            for s in range(args.scenes):
                check_output(walk_output(args, scene_id_for(args.split, s)), args.format)
        except (ValueError, FileExistsError) as e:
            p.error(str(e))
    if args.format != "dataset":
        return export_walks(args)
    stats = generate_split(args.output, args.split, args.scenes, args.episodes_per_scene, args.frames_per_episode,
                           args.size, args.seed, args.hfov, args.camera_height, workers=args.workers)
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in stats.items()}))
    if not args.no_validate:
        from detic_memory.data.validate import validate_dataset

        report = validate_dataset(os.path.join(args.output, "annotations.json"), check_depth_content=False)
        print(report.format(max_lines=20))
        return 0 if report.ok else 1
    return 0


def walk_output(args, scene_id: str) -> str:
    """Where the walk of ``scene_id`` goes: ``--output`` itself for one scene; for several, inside it: a folder (TUM,
    a ROS 2 bag) or ``<scene>.bag`` (a ROS 1 bag)."""
    if args.scenes == 1:
        return args.output
    if args.format == "rosbag":
        return os.path.join(args.output, f"{scene_id}.bag")
    return os.path.join(args.output, scene_id)


def export_walk(args, split_json: str, output: str, scene_id: str):
    rate = 10.0 if args.rate is None else args.rate
    if args.format == "tum":
        from embodied_bench.synthetic.export_tum import export_tum_folder

        return export_tum_folder(split_json, output, scene_id, rate=rate)
    from embodied_bench.synthetic.export_rosbag import export_rosbag

    return export_rosbag(split_json, output, args.format, scene_id, rate=rate, color=args.color_encoding or "raw",
                         depth=args.depth_encoding or "16UC1", pose_topic=args.pose_topic)


def export_walks(args) -> int:
    import shutil
    import tempfile

    parent = os.path.dirname(os.path.abspath(args.output))
    os.makedirs(parent, exist_ok=True)
    rendered = tempfile.mkdtemp(prefix=".render_", dir=parent)
    try:
        if args.substeps == 1:
            generate_split(rendered, args.split, args.scenes, args.episodes_per_scene, args.frames_per_episode,
                           args.size, args.seed, args.hfov, args.camera_height, workers=args.workers)
        for s in range(args.scenes):
            sid = scene_id_for(args.split, s)
            split_json = os.path.join(rendered, "annotations.json")
            if args.substeps > 1:  # one smooth walk of the scene (the visits renderer, a single visit)
                from embodied_bench.synthetic.visits import render_visits

                made = render_visits(os.path.join(rendered, sid), scene_index=s, split=args.split, seed=args.seed,
                                     visits=1, frames_per_visit=args.episodes_per_scene * args.frames_per_episode,
                                     substeps=args.substeps, episode_steps=args.frames_per_episode // args.substeps,
                                     size=args.size, hfov=args.hfov, camera_height=args.camera_height, place=sid)
                split_json = os.path.join(made["folders"][0], "annotations.json")
            print(json.dumps(export_walk(args, split_json, walk_output(args, sid), sid)))
    finally:
        shutil.rmtree(rendered, ignore_errors=True)
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
