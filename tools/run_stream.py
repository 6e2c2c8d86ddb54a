#!/usr/bin/env python
r"""Run the embodied detector over a recorded RGB-D stream: a TUM-style RGB-D folder, a dataset in the project's
format, the paper's HDF5 episodes, or a ROS bag as a robot records it (a ROS 1 .bag, a ROS 2 bag folder with sqlite3
or MCAP storage, a standalone .mcap), all read directly (see detic_memory/data/streams/, one module a reader).

    # the detector with memory `make demo` trains: its config as trained and its weights
    python tools/run_stream.py --config-file output/demo/implicit_object/config.yaml \
        --input recordings/walk --output output/stream/walk --save-memory output/stream/walk.pth \
        MODEL.WEIGHTS output/demo/implicit_object/model_final.pth

    # the next visit, starting from the memory of the first (the same --stream-id names the place)
    python tools/run_stream.py --config-file ... --input recordings/walk_2 --output output/stream/walk_2 \
        --memory output/stream/walk.pth --stream-id walk MODEL.WEIGHTS ...

    # detect other classes: names encoded by CLIP's text encoder (weights never downloaded), or a built-in vocabulary
    python tools/run_stream.py --config-file ... --input recordings/walk --output output/stream/walk_mugs \
        --vocabulary "mug,laptop,chair" --clip-weights ViT-B-32.pt MODEL.WEIGHTS ...

    # a ROS bag: colour, depth, CameraInfo and TF found by type (name them where there are several); poses from TF
    # (map -> ... -> the colour image's optical frame), or from a pose topic composed with the static transforms
    python tools/run_stream.py --config-file ... --input recordings/robot.bag --output output/stream/robot \
        --world-frame map --start 30 --duration 60 MODEL.WEIGHTS ...
    python tools/run_stream.py --config-file ... --input recordings/robot_ros2/ --output output/stream/robot2 \
        --pose-topic /odom MODEL.WEIGHTS ...

    # a run of days: a checkpoint every 500 frames (and on SIGINT / SIGTERM), gone on with after a crash or a kill
    python tools/run_stream.py --config-file ... --input recordings/robot.bag --output output/stream/robot \
        --autosave-every 500 --on-bad-frame skip MODEL.WEIGHTS ...
    python tools/run_stream.py --resume output/stream/robot

Writes detections.json (COCO results), detections_coco.json (a full COCO file: images, categories, annotations
with scores and, for a model with masks, RLE segmentations), overlays/ (drawn by detectron2's Visualizer), run.mp4
(run.gif without an MP4 encoder), memory_map.png, memory.pth, summary.json (with a bag, the frames it skipped:
without a depth partner, without a pose) and, when the stream has ground truth, recall.json (the paper's
object-recall task) and the run's AP50 (in summary.json). A config without memory runs the base detector on the
same stream, for comparison. run_args.json holds the run's arguments (and working folder), for --resume.

MODEL.WEIGHTS "" runs the config's model untrained, initialised from its SEED (0 where negative): two such runs
give the same detections and memory, noise that checks a recording and the outputs, not a detector.

A frame that cannot be used (an unreadable image or depth, a depth of another size, a pose that is not a finite rigid
transform, intrinsics that are not finite, input the predictor refuses) is skipped with a warning and counted by kind
in summary.json's "skipped" (--on-bad-frame skip), or ends the run (stop: outputs so far written, exit code 1).
With --autosave-every N, checkpoint/ holds the last save (checkpoint.pth, and frames.jsonl: the frames' results so far);
SIGINT / SIGTERM save and exit 128 + the signal's number; --resume OUT goes on after the last save, the video of the
rest in run_resumed_at_<frames done>.mp4 (see detic_memory/runtime/stream_runner.py). A run stopped at a bad frame goes on
from that frame, stopping there again unless it was repaired.
"""
import argparse
import contextlib
import itertools
import json
import os
import shutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from detic_memory.config import load_config  # noqa: E402
from detic_memory.data.streams import BadFrame, BagOptions, load_checked, open_stream  # noqa: E402
from detic_memory.io import atomic_write_json  # noqa: E402
from detic_memory.modeling import memory_enabled  # noqa: E402
from detic_memory.runtime.predictor import BasePredictor, EmbodiedPredictor, check_weights_file  # noqa: E402
from detic_memory.runtime.stream_runner import ON_BAD_FRAME, RunStopped, read_checkpoint, run_stream  # noqa: E402
from detic_memory.vocabulary import add_vocabulary_arguments, vocabulary_from_args, vocabulary_requested  # noqa: E402


def read_frames(stream, max_frames: int = 0) -> dict:
    """Read, decode and check the stream's frames (the first ``max_frames``, or all) as a run would, without a model:
    how many, in how many seconds, and what was skipped (by a bag, and the frames a run cannot use, by kind)."""
    start = time.perf_counter()
    frames, bad = 0, {}
    for frame in itertools.islice(stream, max_frames or None):
        try:
            load_checked(frame)
        except BadFrame as e:
            bad[e.kind] = bad.get(e.kind, 0) + 1
            print(f"[run_stream] WARNING: frame {frames + 1} ({e.kind}): {e}", file=sys.stderr)
        frames += 1
    seconds = time.perf_counter() - start
    out = {"source": stream.source, "kind": stream.kind, "frames": frames, "seconds": round(seconds, 3),
           "frames_per_second": round(frames / seconds, 1) if seconds > 0 else None}
    if getattr(stream, "skipped", None) is not None or bad:
        out["skipped"] = dict(getattr(stream, "skipped", None) or {})
        for kind, n in bad.items():
            out["skipped"][kind] = out["skipped"].get(kind, 0) + n
    return out


RUN_ARGS_FILE = "run_args.json"


@contextlib.contextmanager
def _working_directory(path: str):
    here = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(here)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config-file", default="",
                   help="the detector's config (with memory: MODEL.META_ARCHITECTURE EmbodiedDetector)")
    p.add_argument("--input", default="",
                   help="TUM-style folder, annotations.json (or its folder), .h5 file(s), or a ROS bag (.bag file, "
                        "ROS 2 bag folder, .mcap or .db3 file)")
    p.add_argument("--output", default="", help="folder for the outputs")
    p.add_argument("--memory", default="", help="memory file to start from (e.g. an earlier visit's --save-memory)")
    p.add_argument("--save-memory", default="", help="also save the final memory here")
    p.add_argument("--stream-id", default=None,
                   help="the place's name: the memory every frame reads and writes (default: the stream's scene id; "
                        "a TUM-style folder's is its folder name). Use one name across visits of one place")
    p.add_argument("--intrinsics", type=float, nargs=4, default=None, metavar=("FX", "FY", "CX", "CY"),
                   help="a TUM-style folder's camera (default: its intrinsics.txt)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="depth units per metre (default: a TUM-style folder's 5000; a bag's 16UC1 1000, millimetres; "
                        "a bag's 32FC1 depth is metres)")
    p.add_argument("--poses", default="groundtruth.txt", help="a TUM-style folder's poses file")
    p.add_argument("--world-up", choices=["z", "y", "-y"], default="z", help="a TUM-style folder's world up axis")
    p.add_argument("--camera", choices=["opencv", "opengl"], default="opencv",
                   help="a TUM-style folder's camera axes")
    p.add_argument("--frames-per-episode", type=int, default=100,
                   help="a TUM-style folder's episode length (memory resets per episode only with "
                        "MODEL.MEMORY.PERSIST episode)")
    bag = p.add_argument_group("ROS bags")
    BagOptions.add_arguments(bag)
    add_vocabulary_arguments(p)
    p.add_argument("--recall-episode-length", type=int, default=100, help="the object-recall task's episodes")
    p.add_argument("--max-frames", type=int, default=0, help="only the first N frames (0: all)")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--video-part-frames", type=int, default=1000, metavar="N",
                   help="frames of each part of the video (run.mp4, run_part0002.mp4, ...; each finished when full)")
    p.add_argument("--no-overlays", action="store_true")
    p.add_argument("--read-only", action="store_true",
                   help="only read and decode the stream's frames (no model, no outputs) and print how fast: a check "
                        "of a recording before a run (--config-file, when given, gives MODEL.MEMORY.UP_AXIS)")
    long_run = p.add_argument_group("long runs")
    long_run.add_argument("--autosave-every", type=int, default=0, metavar="N",
                          help="save a checkpoint every N frames (and on SIGINT / SIGTERM: save, write the outputs "
                               "so far, exit non-zero), from which --resume goes on (0: none)")
    long_run.add_argument("--resume", default="", metavar="OUT",
                          help="go on with the run that writes OUT (killed, interrupted or stopped) from its last "
                               f"checkpoint, with the arguments it was started with (OUT/{RUN_ARGS_FILE}); no other "
                               "argument")
    long_run.add_argument("--on-bad-frame", choices=ON_BAD_FRAME, default="skip",
                          help="a frame that cannot be used (unreadable image or depth, depth of another size, a "
                               "pose that is not finite and rigid, bad intrinsics): skip it (a warning; counted in "
                               "summary.json's skipped) or stop (outputs so far written; exit code 1)")
    p.add_argument("opts", nargs=argparse.REMAINDER, help="config overrides: KEY VALUE ...")
    args = p.parse_args(argv)
    if args.resume:
        if len(argv) != (1 if argv[0].startswith("--resume=") else 2):
            p.error("--resume OUT takes no other argument: the run goes on with the arguments it was started with")
        out = os.path.abspath(args.resume)
        saved = os.path.join(out, RUN_ARGS_FILE)
        if not os.path.isfile(saved):
            raise FileNotFoundError(f"--resume {args.resume}: no {saved} (the arguments of a run_stream run)")
        with open(saved) as f:
            run_args = json.load(f)
        args = p.parse_args(run_args["argv"])
        args.output = out  # where the run is now, should its folder have moved
        with _working_directory(run_args["cwd"]):  # its relative paths are the start's
            return _run(p, args, run_args["argv"], resuming=True)
    return _run(p, args, argv, resuming=False)


def _run(p, args, argv, resuming: bool) -> int:
    if not args.input:
        p.error("--input is needed")
    if not args.read_only and not (args.config_file and args.output):
        p.error("--config-file and --output are needed (or --read-only)")
    if args.video_part_frames < 1:
        p.error(f"--video-part-frames {args.video_part_frames}: at least 1")
    if args.autosave_every < 0:
        p.error(f"--autosave-every {args.autosave_every}: a number of frames (0: no checkpoints)")
    cfg = load_config(args.config_file, args.opts)
    check_weights_file(cfg)  # before any output is written
    opened = time.perf_counter()
    stream = open_stream(args.input, intrinsics=args.intrinsics, depth_scale=args.depth_scale,
                         frames_per_episode=args.frames_per_episode, poses_file=args.poses, world_up=args.world_up,
                         camera=args.camera, up_axis=cfg.MODEL.MEMORY.UP_AXIS, bag=BagOptions.from_args(args))
    open_seconds = time.perf_counter() - opened  # a bag's index pass
    print(f"[run_stream] {args.input}: {len(stream)} frames ({stream.kind}"
          f"{', with ground truth' if stream.has_ground_truth else ''})")
    if getattr(stream, "skipped", None) is not None:
        print(f"[run_stream] topics {stream.topics}, poses of {stream.camera_frame!r} in {stream.world_frame!r}; "
              f"skipped {stream.skipped}")
    if args.read_only:
        print(json.dumps(dict(read_frames(stream, args.max_frames), open_seconds=round(open_seconds, 3))))
        return 0
    checkpoint = None
    if resuming:
        checkpoint = read_checkpoint(args.output)
        summary_file = os.path.join(args.output, "summary.json")
        if checkpoint is None and os.path.isfile(summary_file):
            with open(summary_file) as f:
                if "stopped" not in json.load(f):
                    print(f"[run_stream] {args.output}: the run is finished (summary.json); nothing to resume")
                    return 0
        if checkpoint is None:
            print(f"[run_stream] {args.output}: no checkpoint; the run starts again from the first frame")
        else:
            print(f"[run_stream] resuming {args.output} after frame {checkpoint['position']} of "
                  f"{checkpoint['total']} ({checkpoint['path']})")
    else:
        os.makedirs(args.output, exist_ok=True)
        atomic_write_json(os.path.join(args.output, RUN_ARGS_FILE), {"argv": list(argv), "cwd": os.getcwd()})
    # the vocabulary first: a missing CLIP weights file is reported before the model is built
    vocabulary = vocabulary_from_args(cfg, args) if vocabulary_requested(args) or args.vocabulary_embeddings else None
    if memory_enabled(cfg):
        predictor = EmbodiedPredictor(cfg)
    else:
        if args.memory or args.save_memory:
            raise ValueError(f"--config-file {args.config_file} has no memory (MODEL.MEMORY.ENABLED False): "
                             "--memory / --save-memory need one")
        predictor = BasePredictor(cfg)
        print("[run_stream] the config has no memory: running the base detector (no memory map or file)")
    if vocabulary is not None:
        predictor.set_vocabulary(vocabulary)
        print(f"[run_stream] vocabulary of {len(vocabulary)} classes ({vocabulary.source}): "
              f"{', '.join(vocabulary.names[:10])}{' ...' if len(vocabulary) > 10 else ''}")
    if args.memory and checkpoint is None:  # a checkpoint holds the memory the run had (this one's, decayed, with it)
        if not os.path.isfile(args.memory):
            raise FileNotFoundError(f"--memory {args.memory}: no such file")
        loaded = predictor.load_memory(args.memory)
        print(f"[run_stream] memory of {loaded} loaded from {args.memory}")
        used = {args.stream_id} if args.stream_id is not None else {f.scene_id for f in stream.frames}
        if not used & set(loaded):
            print(f"[run_stream] WARNING: this run reads and writes the memory of {sorted(used, key=str)}, and "
                  f"{args.memory} holds {loaded}: the loaded memory will not be used. Pass --stream-id with the "
                  "name the earlier visit saved", file=sys.stderr)
    try:
        summary = run_stream(predictor, stream, args.output, stream_id=args.stream_id, video=not args.no_video,
                             overlays=not args.no_overlays, max_frames=args.max_frames,
                             recall_episode_length=args.recall_episode_length, autosave_every=args.autosave_every,
                             on_bad_frame=args.on_bad_frame, resume=checkpoint,
                             video_part_frames=args.video_part_frames)
    except RunStopped as e:
        again = f"; go on with: tools/run_stream.py --resume {args.output}" if args.autosave_every else ""
        print(f"[run_stream] {e}{again}", file=sys.stderr)
        print(json.dumps(e.summary))
        return e.exit_code
    if args.save_memory:
        os.makedirs(os.path.dirname(os.path.abspath(args.save_memory)), exist_ok=True)
        tmp = args.save_memory + ".tmp"
        shutil.copyfile(os.path.join(args.output, "memory.pth"), tmp)
        os.replace(tmp, args.save_memory)
        summary["written"]["saved_memory"] = args.save_memory
    print(f"[run_stream] {summary['frames']} frames in {summary['seconds']:.1f} s: "
          f"{summary['frames_per_second']:.2f} frames/s")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
