"""Recorded streams (detic_memory.data.streams), the TUM-style export, and tools/run_stream.py end to end."""
import os

import numpy as np
import pytest
import torch
from pycocotools.coco import COCO

from detic_memory.data.converters.conventions import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from detic_memory.data.format import load_json
from detic_memory.data.streams import open_stream, read_intrinsics_file

from helpers import REPO, load_tool, write_paper_hdf5_episode, write_synthetic_recording

make_synthetic = load_tool("make_synthetic")
run_stream = load_tool("run_stream")

MEMORY_CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    return write_synthetic_recording(tmp_path_factory.mktemp("tum") / "walk", "tum", 2, 3)


def test_quaternion_round_trip_by_hand():
    # 90 degrees about z: (x, y, z, w) = (0, 0, sin 45, cos 45)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(matrix_to_quat_xyzw(R), [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    # 180 degrees about x (trace -1: the branch without w first)
    np.testing.assert_allclose(matrix_to_quat_xyzw(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0], atol=1e-12)
    rng = np.random.default_rng(0)
    for q in rng.normal(size=(20, 4)):
        q = q / np.linalg.norm(q) * (1 if q[3] >= 0 else -1)
        np.testing.assert_allclose(matrix_to_quat_xyzw(quat_xyzw_to_matrix(q)), q, atol=1e-9)


def test_the_tum_export_reads_back_as_the_walk_it_was(walk):
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "intrinsics.txt", "annotations.json"):
        assert os.path.isfile(os.path.join(walk, name)), name
    assert read_intrinsics_file(os.path.join(walk, "intrinsics.txt")) == [32.0, 32.0, 31.5, 23.5]  # 90 deg, 64 x 48
    stream = open_stream(walk)
    truth = load_json(os.path.join(walk, "annotations.json"))
    assert stream.kind == "tum" and len(stream) == 6 and stream.has_ground_truth
    for frame, im in zip(stream, truth["images"]):
        assert frame.name == im["file_name"]
        np.testing.assert_allclose(frame.pose, np.array(im["pose"]), atol=1e-8)  # through the quaternion file
        boxes = [a["bbox"] for a in truth["annotations"] if a["image_id"] == im["id"]]
        np.testing.assert_allclose(frame.gt_boxes, [[x, y, x + w, y + h] for x, y, w, h in boxes])
    rgb, depth = stream.frames[0].load()
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
    # the same walk read as a dataset in the project's format gives the same frames
    as_dataset = open_stream(os.path.join(walk, "annotations.json"))
    assert as_dataset.kind == "dataset" and [f.name for f in as_dataset] == [f.name for f in stream]
    np.testing.assert_allclose(as_dataset.frames[0].load()[1], depth, atol=2e-4)  # 1/5000 m steps


def test_a_smooth_tum_walk_moves_a_quarter_step_between_frames(tmp_path):
    """--substeps 4: the path's steps (0.25 m forward, or a turn of at most 50 degrees) are 4 frames each, so
    consecutive frames are at most 0.0625 m and 12.5 degrees apart (but where the walk goes on with a new episode,
    or a frame inside an object was left out)."""
    folder = write_synthetic_recording(tmp_path / "smooth", "tum", 2, 8, "64x48", "--substeps", "4")
    stream = open_stream(folder)
    assert len(stream) == 16 and stream.has_ground_truth
    poses = np.stack([f.pose for f in stream])
    moved = np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1)
    heading = np.arctan2(poses[:, 1, 2], poses[:, 0, 2])
    turned = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
    small = (moved <= 0.0625 + 1e-6) & (turned <= np.radians(12.5) + 1e-6)
    assert small.mean() >= 0.8, (moved, np.degrees(turned))
    with pytest.raises(SystemExit):  # 8 frames are not whole steps of 3
        make_synthetic.main(["--format", "tum", "--output", folder, "--frames-per-episode", "8", "--substeps", "3"])


def test_hdf5_episodes_are_read_directly(tmp_path):
    os.makedirs(tmp_path / "sceneA")
    rgb = write_paper_hdf5_episode(str(tmp_path / "sceneA" / "ep1.h5"))
    write_paper_hdf5_episode(str(tmp_path / "sceneA" / "ep2.h5"), F=2)
    stream = open_stream(str(tmp_path / "sceneA"))
    assert stream.kind == "hdf5" and len(stream) == 5
    assert [(f.scene_id, f.episode_id, f.frame_index) for f in stream][:4] == [
        ("sceneA", "ep1", 0), ("sceneA", "ep1", 1), ("sceneA", "ep1", 2), ("sceneA", "ep2", 0)]
    frame = stream.frames[1]
    got_rgb, depth = frame.load()
    assert np.array_equal(got_rgb, rgb[1]) and depth[1, 1] == pytest.approx(2.0)  # stored metres / 10
    np.testing.assert_allclose(frame.gt_boxes, [[10.0, 5.0, 30.0, 25.0]])
    assert frame.gt_classes.tolist() == [3]
    np.testing.assert_allclose(frame.pose[:3, 3], [1.0, 2.0, 1.25])


def test_streams_it_cannot_read_say_what_is_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file or folder"):
        open_stream(str(tmp_path / "nothing"))
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match=r"no groundtruth.txt .* no .h5 episode files and no annotations.json.*notes"):
        open_stream(str(tmp_path / "empty"))
    rec = tmp_path / "rec"
    (rec / "rgb").mkdir(parents=True)
    (rec / "depth").mkdir()
    (rec / "groundtruth.txt").write_text("0.0 0 0 0 0 0 0 1\n")
    with pytest.raises(FileNotFoundError, match="intrinsics.txt: no intrinsics for the RGB-D folder"):
        open_stream(str(rec))
    (rec / "intrinsics.txt").write_text("500 500 320\n")
    with pytest.raises(ValueError, match=r"intrinsics.txt: expected 'fx fy cx cy' \(4 numbers\), got '500 500 320'"):
        open_stream(str(rec))
    (rec / "intrinsics.txt").write_text("500 500 320 240\n")
    with pytest.raises(ValueError, match="no frame has RGB, depth and a pose"):
        open_stream(str(rec))
    (tmp_path / "bad.txt").write_text("x")
    with pytest.raises(ValueError, match="not a stream"):
        open_stream(str(tmp_path / "bad.txt"))


def _memory(path):
    data = torch.load(path, weights_only=True)
    (state,) = [s["state"] for s in data["streams"].values()]
    return data, state


@pytest.mark.slow
def test_run_stream_end_to_end_and_the_next_visit(walk, tmp_path, capsys):
    # untrained weights: W_m starts at zero, so memory changes no detection, and the second visit of the same walk
    # detects and writes exactly what the first did
    opts = ["MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.MEMORY.SCORE_THRESH", "0.0",
            "MODEL.DEVICE", "cpu"]
    first, saved = str(tmp_path / "first"), str(tmp_path / "visit1.pth")
    torch.manual_seed(0)
    assert run_stream.main(["--config-file", MEMORY_CONFIG, "--input", walk, "--output", first, "--save-memory",
                            saved, "--stream-id", "home"] + opts) == 0
    for name in ("detections.json", "detections_coco.json", "memory_map.png", "memory.pth", "recall.json",
                 "summary.json"):
        assert os.path.isfile(os.path.join(first, name)), name
    video = [n for n in os.listdir(first) if n.startswith("run.")]
    assert video in (["run.mp4"], ["run.gif"]) and os.path.getsize(os.path.join(first, video[0])) > 0
    assert sorted(os.listdir(os.path.join(first, "overlays"))) == [f"{k:06d}.jpg" for k in range(6)]
    detections = load_json(os.path.join(first, "detections.json"))
    names = {f["file_name"] for f in load_json(os.path.join(walk, "annotations.json"))["images"]}
    assert detections and {d["file_name"] for d in detections} <= names
    assert {d["image_id"] for d in detections} <= set(range(1, 7))
    summary = load_json(os.path.join(first, "summary.json"))
    assert summary["frames"] == 6 and summary["frames_per_second"] > 0 and "ap50" in summary
    recall = load_json(os.path.join(first, "recall.json"))
    assert recall["overall"]["episodes"] == 1 and recall["rules"]["num_classes"] == 15
    coco = COCO(os.path.join(first, "detections_coco.json"))  # the same detections as a full COCO file
    assert len(coco.dataset["annotations"]) == len(detections) and summary["written"]["detections_coco"]
    assert [(c["id"], c["name"]) for c in coco.dataset["categories"]] == list(enumerate(recall["classes"], 1))
    assert [(im["id"], im["file_name"], im["height"], im["width"]) for im in coco.dataset["images"]] == [
        (k + 1, f.name, 48, 64) for k, f in enumerate(open_stream(walk))]
    data1, state1 = _memory(saved)
    assert list(data1["streams"]) == ["home"]
    # the next visit, from the first visit's memory: every cell's V and M now count both visits
    second = str(tmp_path / "second")
    torch.manual_seed(0)
    assert run_stream.main(["--config-file", MEMORY_CONFIG, "--input", walk, "--output", second, "--memory", saved,
                            "--stream-id", "home"] + opts) == 0
    _, state2 = _memory(os.path.join(second, "memory.pth"))
    n = len(state1["keys"])  # a saved state holds its used rows only
    assert n > 0 and len(state1["features"]) > 0  # cells seen and objects written
    assert torch.equal(state2["keys"], state1["keys"]) and torch.equal(state2["feature_index"], state1["feature_index"])
    assert torch.equal(state2["counts"], 2 * state1["counts"])
    torch.testing.assert_close(state2["features"], 2 * state1["features"])
    # with forgetting: the loaded V halved (rounded, at least 1) before this visit's adds its own
    third = str(tmp_path / "third")
    torch.manual_seed(0)
    assert run_stream.main(["--config-file", MEMORY_CONFIG, "--input", walk, "--output", third, "--memory", saved,
                            "--stream-id", "home", "--no-video", "--no-overlays"] + opts +
                           ["MODEL.MEMORY.DECAY", "0.5"]) == 0
    _, state3 = _memory(os.path.join(third, "memory.pth"))
    v1 = state1["counts"]
    assert torch.equal(state3["keys"], state1["keys"])
    assert torch.equal(state3["counts"], torch.round(v1.double() * 0.5).clamp(min=1).long() + v1)
    assert not os.path.exists(os.path.join(third, "overlays")) and not any(
        name.startswith("run.") for name in os.listdir(third))
    # a memory file of another place than the run's: said, not silently ignored
    capsys.readouterr()
    assert run_stream.main(["--config-file", MEMORY_CONFIG, "--input", walk, "--output", str(tmp_path / "fourth"),
                            "--memory", saved, "--max-frames", "1", "--no-video", "--no-overlays"] + opts) == 0
    err = capsys.readouterr().err
    assert "WARNING: this run reads and writes the memory of ['walk']" in err and "holds ['home']" in err


def test_run_stream_refuses_a_missing_weights_file(walk, tmp_path):
    with pytest.raises(FileNotFoundError, match="MODEL.WEIGHTS /no/such/model.pth: no such file"):
        run_stream.main(["--config-file", MEMORY_CONFIG, "--input", walk, "--output", str(tmp_path / "x"),
                         "MODEL.WEIGHTS", "/no/such/model.pth"])
