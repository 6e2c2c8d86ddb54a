#!/usr/bin/env python
"""Render a synthetic embodied split (procedural indoor scenes, RGB-D frames with poses and annotations).

Example (the folder is the split folder that holds annotations.json; `datasets/synthetic/<split>` is what the
builtin dataset names `embodied_synthetic_<split>` look for):

    python tools/make_synthetic.py --output datasets/synthetic/train --split train \
        --scenes 2 --episodes-per-scene 10 --frames-per-episode 20 --size 320x240 --seed 0

With ``--format tum`` each scene's walk is written as a TUM-style RGB-D folder instead (rgb/, depth/, rgb.txt,
depth.txt, groundtruth.txt, intrinsics.txt, and the ground truth as annotations.json), as a robot records it, for
``tools/run_stream.py``: ``--output`` is that folder for one scene, and holds one folder per scene for several:

    python tools/make_synthetic.py --format tum --output recordings/walk --split test \
        --scenes 1 --episodes-per-scene 5 --frames-per-episode 20 --size 320x240 --substeps 4

``--substeps N`` (TUM only) renders the walk smooth, as a robot's recording is: each step of the random path is N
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
                   help="--format tum: frames per step of the path (poses interpolated; 1: the split's own frames)")
    p.add_argument("--format", choices=["dataset", "tum"], default="dataset",
                   help="dataset: the project's format (annotations.json over rgb/, depth/); tum: a TUM-style RGB-D "
                        "folder per scene (see above)")
    args = p.parse_args(argv)
    if args.substeps < 1:
        p.error(f"--substeps must be >= 1, got {args.substeps}")
    if args.substeps > 1 and args.format != "tum":
        p.error("--substeps smooths a TUM-style walk (--format tum); a dataset split keeps its episodes' frames")
    if args.substeps > 1 and args.frames_per_episode % args.substeps:
        p.error(f"--frames-per-episode {args.frames_per_episode} is not a whole number of steps of --substeps "
                f"{args.substeps} frames")
    if args.format == "tum":
        return export_tum(args)
    stats = generate_split(args.output, args.split, args.scenes, args.episodes_per_scene, args.frames_per_episode,
                           args.size, args.seed, args.hfov, args.camera_height, workers=args.workers)
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in stats.items()}))
    if not args.no_validate:
        from detic_memory.data.validate import validate_dataset

        report = validate_dataset(os.path.join(args.output, "annotations.json"), check_depth_content=False)
        print(report.format(max_lines=20))
        return 0 if report.ok else 1
    return 0


def export_tum(args) -> int:
    import shutil
    import tempfile

    from embodied_bench.synthetic.export_tum import export_tum_folder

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
            folder = args.output if args.scenes == 1 else os.path.join(args.output, sid)
            print(json.dumps(export_tum_folder(split_json, folder, sid)))
    finally:
        shutil.rmtree(rendered, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
