"""Robot recordings read as streams: the synthetic walk exported as a ROS 1 bag, a ROS 2 bag (sqlite3), an MCAP bag
folder and a standalone MCAP file (embodied_bench/synthetic/export_rosbag.py), opened by open_stream (the ROS bag
reader, detic_memory/data/streams/rosbag.py) and run end to end by tools/run_stream.py.

What these tests take of the reader: ``open_stream(path, pose_topic=..., world_frame=...)`` opens a ``.bag`` file, a
ROS 2 bag folder or a ``.mcap`` file; the stream has ``len()`` and iterates frames with ``.intrinsics`` (3 x 3),
``.pose`` (4 x 4 camera-to-world, OpenCV camera axes, world = ``world_frame``, default ``map``) and ``.load()`` ->
(rgb H x W x 3 uint8, depth H x W float32 metres, 0 where there is no return); ``pose_topic`` (a PoseStamped or an
Odometry topic) gives base_link's pose in the topic's frame, composed with the static TF to the camera; without it
the poses are TF's. tools/run_stream.py takes a bag as ``--input`` with ``--pose-topic`` and ``--max-time-diff``
(seconds, colour to depth pairing).
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import detic_memory.data.streams.rosbag  # noqa: F401  (the reader: these tests fail here, loudly, without it)
from detic_memory.data.format import load_json, read_depth, read_rgb
from detic_memory.data.streams import open_stream
from embodied_bench.synthetic.export_rosbag import MAP_TO_ODOM, export_rosbag
from embodied_bench.synthetic.generate import generate_split

from helpers import REPO

W, H = 64, 48
EPISODES, FRAMES = 2, 3
N = EPISODES * FRAMES
MEMORY_CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("split") / "test")
    generate_split(folder, "test", 1, EPISODES, FRAMES, (W, H), seed=5, progress=False)
    split_json = os.path.join(folder, "annotations.json")
    return split_json, load_json(split_json)["images"]  # one scene, in walk order


def rotation_error(Ra, Rb):
    return float(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1.0, 1.0)))


def assert_pose_close(got, want):
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    assert got.shape == (4, 4)
    assert np.linalg.norm(got[:3, 3] - want[:3, 3]) < 1e-3
    assert rotation_error(got[:3, :3], want[:3, :3]) < 1e-4


CASES = {  # name: (fmt, output name, color, depth, export with /pose and /odom, open_stream's options, world)
    "rosbag-raw-16UC1-tf": ("rosbag", "walk.bag", "raw", "16UC1", False, {}, "map"),
    "rosbag-png-32FC1-pose": ("rosbag", "walk.bag", "png", "32FC1", True, {"pose_topic": "/pose"}, "map"),
    "rosbag2-png-16UC1-tf": ("rosbag2", "walk", "png", "16UC1", False, {}, "map"),
    "rosbag2-raw-32FC1-odom": ("rosbag2", "walk", "raw", "32FC1", True,
                               {"pose_topic": "/odom", "world_frame": "odom"}, "odom"),
    "mcap-raw-16UC1-tf-odom-world": ("mcap", "walk", "raw", "16UC1", False, {"world_frame": "odom"}, "odom"),
    "mcap-file-png-32FC1-pose": ("mcap", "walk.mcap", "png", "32FC1", True, {"pose_topic": "/pose"}, "map"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_open_stream_reads_a_bag_as_the_walk_it_was(split, tmp_path, case):
    fmt, name, color, depth, pose_topic, options, world = CASES[case]
    split_json, images = split
    root = os.path.dirname(split_json)
    bag = str(tmp_path / name)
    export_rosbag(split_json, bag, fmt, color=color, depth=depth, pose_topic=pose_topic)
    stream = open_stream(bag, **options)
    assert len(stream) == N
    to_world = np.eye(4) if world == "map" else np.linalg.inv(MAP_TO_ODOM)  # the walk's world is the map
    for frame, im in zip(stream, images):
        np.testing.assert_allclose(frame.intrinsics, im["intrinsics"], atol=1e-9)
        assert_pose_close(frame.pose, to_world @ np.array(im["pose"]))
        rgb, metres = frame.load()
        assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8
        np.testing.assert_array_equal(rgb, read_rgb(os.path.join(root, im["file_name"])))  # raw and png: lossless
        truth = read_depth(os.path.join(root, im["depth_file_name"]), float(im["depth_scale"]))
        assert metres.shape == (H, W) and metres.dtype == np.float32
        assert np.all(np.isfinite(metres)) and np.array_equal(metres == 0, truth == 0)
        assert np.abs(metres - truth).max() <= 1e-3 + 1e-6
    # the ground truth beside the bag, matched by stamp: each frame's boxes (XYXY) and 0-based classes
    assert stream.has_ground_truth
    data = load_json(split_json)
    category = {c["id"]: k for k, c in enumerate(sorted(data["categories"], key=lambda c: c["id"]))}
    for frame, im in zip(stream.frames, images):
        anns = [a for a in data["annotations"] if a["image_id"] == im["id"] and not a.get("iscrowd", 0)]
        want = np.array([[x, y, x + w, y + h] for x, y, w, h in (a["bbox"] for a in anns)]).reshape(-1, 4)
        np.testing.assert_allclose(frame.gt_boxes, want, atol=1e-6)
        assert frame.gt_classes.tolist() == [category[a["category_id"]] for a in anns]


def test_ground_truth_without_stamps_is_refused_by_name(split, tmp_path):
    from detic_memory.data.streams.rosbag import BagError, ground_truth_file

    bag = str(tmp_path / "walk.bag")
    export_rosbag(split[0], bag, "rosbag")
    truth = load_json(ground_truth_file(bag))
    del truth["images"][2]["stamp_ns"]
    with open(ground_truth_file(bag), "w") as f:
        json.dump(truth, f)
    with pytest.raises(BagError, match=r"walk.annotations.json: image .* has no integer 'stamp_ns'"):
        open_stream(bag)


def test_a_compressed_jpeg_bag_decodes_to_the_rendered_frames(split, tmp_path):
    split_json, images = split
    bag = str(tmp_path / "walk.bag")
    export_rosbag(split_json, bag, "rosbag", color="jpeg")
    stream = open_stream(bag)
    assert len(stream) == N
    for frame, im in zip(stream, images):
        rgb, _ = frame.load()
        want = read_rgb(os.path.join(os.path.dirname(split_json), im["file_name"])).astype(np.int16)
        assert np.abs(rgb.astype(np.int16) - want).mean() < 2.0  # the same JPEG bytes; decoders differ slightly


# tools/run_stream.py as __main__ in a fresh process, torch's generator seeded first (a fresh process's is seeded at
# random, and the random weights must be the same in every run)
SEEDED_MAIN = ("import runpy, sys, torch; torch.manual_seed(0); sys.argv = sys.argv[1:]; "
               "runpy.run_path(sys.argv[0], run_name='__main__')")


def run_tool(*argv):
    env = dict(os.environ, PYTHONPATH=REPO, OMP_NUM_THREADS="1")
    done = subprocess.run([sys.executable, "-c", SEEDED_MAIN, os.path.join(REPO, "tools", "run_stream.py"), *argv],
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done


def _memory(path):
    data = torch.load(path, weights_only=True)
    (state,) = [s["state"] for s in data["streams"].values()]
    return data, state


@pytest.mark.slow
def test_run_stream_on_a_bag_end_to_end_and_the_next_visit(split, tmp_path):
    # untrained weights: W_m starts at zero, so memory changes no detection, and the second visit of the same walk
    # detects and writes exactly what the first did
    opts = ["MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.MEMORY.SCORE_THRESH", "0.0",
            "MODEL.DEVICE", "cpu"]
    bag = str(tmp_path / "walk.bag")
    export_rosbag(split[0], bag, "rosbag", color="png", pose_topic=True)
    first, saved = str(tmp_path / "first"), str(tmp_path / "visit1.pth")
    run_tool("--config-file", MEMORY_CONFIG, "--input", bag, "--output", first, "--save-memory", saved,
             "--stream-id", "home", *opts)
    for name in ("detections.json", "memory_map.png", "memory.pth", "summary.json"):
        assert os.path.isfile(os.path.join(first, name)), name
    assert sorted(os.listdir(os.path.join(first, "overlays"))) == [f"{k:06d}.jpg" for k in range(N)]
    assert load_json(os.path.join(first, "detections.json"))
    summary = load_json(os.path.join(first, "summary.json"))
    assert summary["frames"] == N and summary["skipped"] == {"no_depth_partner": 0, "no_pose": 0}
    assert os.path.isfile(os.path.join(first, "recall.json"))  # the bag's ground truth: the object-recall task
    data1, state1 = _memory(saved)
    assert list(data1["streams"]) == ["home"]
    # the next visit, from the first visit's memory: every cell's V and M now count both visits
    second = str(tmp_path / "second")
    run_tool("--config-file", MEMORY_CONFIG, "--input", bag, "--output", second, "--memory", saved,
             "--stream-id", "home", "--no-video", "--no-overlays", *opts)
    _, state2 = _memory(os.path.join(second, "memory.pth"))
    assert len(state1["keys"]) > 0 and len(state1["features"]) > 0  # cells seen and objects written
    assert torch.equal(state2["keys"], state1["keys"]) and torch.equal(state2["feature_index"], state1["feature_index"])
    assert torch.equal(state2["counts"], 2 * state1["counts"])
    torch.testing.assert_close(state2["features"], 2 * state1["features"])
    # the reader's flags: poses from /pose, depth 10 ms after colour paired within 20 ms, a ROS 2 bag
    offset = str(tmp_path / "offset")
    export_rosbag(split[0], offset, "rosbag2", pose_topic=True, depth_offset=0.01)
    third = str(tmp_path / "third")
    run_tool("--config-file", MEMORY_CONFIG, "--input", offset, "--output", third, "--pose-topic", "/pose",
             "--world-frame", "map", "--max-time-diff", "0.02", "--stream-id", "home", "--no-video", "--no-overlays",
             *opts)
    assert load_json(os.path.join(third, "summary.json"))["frames"] == N
    _, state3 = _memory(os.path.join(third, "memory.pth"))
    assert len(state3["keys"]) > 0


@pytest.mark.slow
def test_run_stream_read_only_reads_every_frame_of_a_bag_without_a_model(split, tmp_path):
    bag = str(tmp_path / "walk.bag")
    export_rosbag(split[0], bag, "rosbag", color="png")
    env = dict(os.environ, PYTHONPATH=REPO, OMP_NUM_THREADS="1")
    tool = os.path.join(REPO, "tools", "run_stream.py")
    done = subprocess.run([sys.executable, tool, "--input", bag, "--read-only"], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["frames"] == N and report["kind"] == "rosbag1"
    assert report["skipped"] == {"no_depth_partner": 0, "no_pose": 0}
    assert report["seconds"] >= 0 and report["open_seconds"] >= 0
    missing = subprocess.run([sys.executable, tool, "--input", bag], env=env, cwd=REPO, capture_output=True,
                             text=True, timeout=300)
    assert missing.returncode == 2 and "--config-file and --output are needed (or --read-only)" in missing.stderr
