"""Long runs of tools/run_stream.py: checkpoints (--autosave-every), a run killed (SIGKILL) or stopped (SIGTERM) and
gone on with (--resume OUT) ending as the run that was never interrupted, bit for bit; and frames that cannot be used
(--on-bad-frame) skipped, counted and kept out of the memory, or stopping the run.

The model is untrained, built once from a seeded initialisation and saved (MODEL.WEIGHTS), so that every run, in this
process or another, starts from the same weights; W_m is random (PROJ_INIT xavier), so that what the memory holds
changes the detections of the frames after; sensor noise is on, so that the runs draw from a random generator.
"""
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from PIL import Image

from detic_memory.config import load_config
from detic_memory.data.format import load_json
from detic_memory.data.streams import BadFrame, RecordedStream, StreamFrame, load_checked, open_stream
from detic_memory.geometry import intrinsics_problem, pose_problem
from detic_memory.modeling import build_model
from detic_memory.runtime.predictor import EmbodiedPredictor
from detic_memory.runtime.stream_runner import RunStopped, read_checkpoint
from detic_memory.runtime.stream_runner import run_stream as run_stream_api

from helpers import REPO, load_tool, write_synthetic_recording

run_stream = load_tool("run_stream")

MEMORY_CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
SMALL = ["MODEL.DEVICE", "cpu", "INPUT.MIN_SIZE_TEST", "48", "INPUT.MAX_SIZE_TEST", "64"]
FRAMES = 24  # the walk of the interrupted runs


def _walk(folder, episodes, frames):
    return write_synthetic_recording(folder, "tum", episodes, frames)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("weights") / "untrained.pth")
    torch.manual_seed(0)
    model = build_model(load_config(MEMORY_CONFIG, SMALL + ["MODEL.MEMORY.PROJ_INIT", "xavier"]))
    torch.save({"model": model.state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def opts(weights):
    # sensor noise: a random generator whose state a checkpoint must hold too
    return ["MODEL.WEIGHTS", weights, "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.MEMORY.SCORE_THRESH",
            "0.0", "MODEL.MEMORY.NOISE.DEPTH_STD", "0.02", "MODEL.MEMORY.NOISE.POSITION_STD", "0.05"] + SMALL


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    return _walk(str(tmp_path_factory.mktemp("tum") / "walk"), 2, FRAMES // 2)


@pytest.fixture(scope="module")
def uninterrupted(walk, opts, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "uninterrupted")
    assert run_stream.main(["--config-file", MEMORY_CONFIG, "--input", walk, "--output", out, "--no-video",
                            "--no-overlays"] + opts) == 0
    return out


def _states(path):
    return {sid: entry["state"] for sid, entry in torch.load(path, weights_only=True)["streams"].items()}


def assert_same_memory(path_a, path_b):
    a, b = _states(path_a), _states(path_b)
    assert list(a) == list(b)
    for sid in a:
        assert sorted(a[sid]) == sorted(b[sid])
        for key, value in a[sid].items():
            if torch.is_tensor(value):
                assert value.dtype == b[sid][key].dtype and torch.equal(value, b[sid][key]), (sid, key)
            else:
                assert value == b[sid][key], (sid, key)
    assert sum(len(s["keys"]) for s in a.values()) > 0  # something was written


def assert_same_outputs(out, reference):
    assert_same_memory(os.path.join(out, "memory.pth"), os.path.join(reference, "memory.pth"))
    for name in ("detections.json", "detections_coco.json", "recall.json"):
        assert load_json(os.path.join(out, name)) == load_json(os.path.join(reference, name)), name
    detections = load_json(os.path.join(out, "detections.json"))
    assert sorted({d["image_id"] for d in detections}) == list(range(1, FRAMES + 1))  # every frame, once:
    images = load_json(os.path.join(out, "detections_coco.json"))["images"]
    assert [im["id"] for im in images] == list(range(1, FRAMES + 1))
    summary, ref = load_json(os.path.join(out, "summary.json")), load_json(os.path.join(reference, "summary.json"))
    assert summary["frames"] == FRAMES and summary["ap50"] == ref["ap50"] and summary["recall"] == ref["recall"]
    assert "stopped" not in summary and not os.path.exists(os.path.join(out, "checkpoint"))  # finished


def _start(walk, out, opts, *extra):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=REPO)
    cmd = [sys.executable, os.path.join(REPO, "tools", "run_stream.py"), "--config-file", MEMORY_CONFIG, "--input",
           walk, "--output", out, "--no-overlays"] + list(extra) + opts
    log = open(out + ".log", "wb")
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=REPO), log


def _wait_for_checkpoint(process, out, timeout=180.0):
    path = os.path.join(out, "checkpoint", "checkpoint.pth")
    deadline = time.monotonic() + timeout
    while not os.path.isfile(path):
        assert process.poll() is None, open(out + ".log").read()[-3000:]
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.01)


@pytest.mark.slow
def test_a_killed_run_goes_on_from_its_last_checkpoint_to_the_uninterrupted_run(walk, opts, uninterrupted, tmp_path):
    out = str(tmp_path / "killed")
    process, log = _start(walk, out, opts, "--autosave-every", "2", "--no-video")
    try:
        _wait_for_checkpoint(process, out)
        process.send_signal(signal.SIGKILL)
        assert process.wait(60) == -signal.SIGKILL
    finally:
        process.kill()
        log.close()
    checkpoint = read_checkpoint(out)
    assert 0 < checkpoint["position"] < FRAMES and checkpoint["position"] % 2 == 0
    assert load_json(os.path.join(out, "run_args.json"))["argv"][:2] == ["--config-file", MEMORY_CONFIG]
    assert run_stream.main(["--resume", out]) == 0
    assert_same_outputs(out, uninterrupted)
    assert load_json(os.path.join(out, "summary.json"))["resumed_at"] == checkpoint["position"]
    assert run_stream.main(["--resume", out]) == 0  # finished: nothing to do
    with pytest.raises(SystemExit):  # --resume takes the run's own arguments, no others
        run_stream.main(["--resume", out, "--max-frames", "3"])


@pytest.mark.slow
def test_a_run_stopped_by_sigterm_saves_and_exits_non_zero_then_goes_on(walk, opts, uninterrupted, tmp_path):
    out = str(tmp_path / "terminated")
    process, log = _start(walk, out, opts, "--autosave-every", "3")  # with the video
    try:
        _wait_for_checkpoint(process, out)
        process.send_signal(signal.SIGTERM)
        assert process.wait(120) == 128 + signal.SIGTERM
    finally:
        process.kill()
        log.close()
    summary = load_json(os.path.join(out, "summary.json"))
    position = read_checkpoint(out)["position"]
    assert summary["stopped"].startswith("interrupted by SIGTERM") and summary["frames_read"] == position < FRAMES
    assert summary["frames"] == position and os.path.isfile(os.path.join(out, "memory.pth"))
    assert "--resume" in open(out + ".log").read()
    first_video = summary["written"]["video"]
    assert first_video in ("run.mp4", "run.gif") and os.path.getsize(os.path.join(out, first_video)) > 0
    assert run_stream.main(["--resume", out]) == 0
    assert_same_outputs(out, uninterrupted)
    written = load_json(os.path.join(out, "summary.json"))["written"]
    rest = f"run_resumed_at_{position:06d}{os.path.splitext(first_video)[1]}"
    assert written["video"] == rest and written["video_parts"] == [first_video, rest]
    assert os.path.getsize(os.path.join(out, rest)) > 0


BROKEN = {  # frame position: what is wrong with it
    4: "unreadable_image", 13: "unreadable_depth", 22: "depth_size", 31: "bad_pose"}


@pytest.fixture(scope="module")
def broken_walk(tmp_path_factory):
    """A walk of 40 frames, 4 of them (10 %) broken, and the same walk without them."""
    root = tmp_path_factory.mktemp("broken")
    folder = _walk(str(root / "walk"), 1, 40)
    frames = open_stream(folder).frames
    depths = dict(ln.split()[:2] for ln in open(os.path.join(folder, "depth.txt")) if not ln.startswith("#"))
    for n, kind in BROKEN.items():
        name = frames[n].name
        stamp = os.path.splitext(os.path.basename(name))[0]
        depth = os.path.join(folder, depths[stamp])
        if kind == "unreadable_image":
            path = os.path.join(folder, name)
            data = open(path, "rb").read()
            open(path, "wb").write(data[:len(data) // 2])  # an image cut off
        elif kind == "unreadable_depth":
            os.remove(depth)
        elif kind == "depth_size":
            Image.fromarray(np.full((24, 32), 5000, np.uint16)).save(depth)
        else:  # a pose line with NaN in it
            lines = open(os.path.join(folder, "groundtruth.txt")).read().splitlines()
            lines = [" ".join([ln.split()[0], "nan"] + ln.split()[2:]) if ln.startswith(stamp) else ln for ln in lines]
            open(os.path.join(folder, "groundtruth.txt"), "w").write("\n".join(lines) + "\n")
    good = str(root / "good")
    shutil.copytree(folder, good)
    names = {frames[n].name for n in BROKEN}
    lines = open(os.path.join(good, "rgb.txt")).read().splitlines()
    open(os.path.join(good, "rgb.txt"), "w").write("\n".join(ln for ln in lines if ln.split()[-1] not in names) + "\n")
    return folder, good, [frames[n].name for n in sorted(BROKEN)]


@pytest.mark.slow
def test_bad_frames_are_skipped_counted_and_kept_out_of_the_memory(broken_walk, opts, tmp_path, capsys):
    folder, good, names = broken_walk
    assert len(open_stream(folder)) == 40 and len(open_stream(good)) == 36  # the bad pose is read, not refused
    out, clean = str(tmp_path / "broken"), str(tmp_path / "good")
    common = ["--config-file", MEMORY_CONFIG, "--no-video", "--no-overlays", "--stream-id", "home"]
    capsys.readouterr()
    assert run_stream.main(common + ["--input", folder, "--output", out] + opts) == 0
    warnings = [ln for ln in capsys.readouterr().err.splitlines() if "WARNING: skipped frame" in ln]
    assert len(warnings) == 4
    for line, n, name in zip(warnings, sorted(BROKEN), names):
        assert f"frame {n + 1} of 40 ({BROKEN[n]})" in line and name in line
    summary = load_json(os.path.join(out, "summary.json"))
    assert summary["skipped"] == {"unreadable_image": 1, "unreadable_depth": 1, "depth_size": 1, "bad_pose": 1}
    assert summary["frames"] == 36 and summary["frames_read"] == 40
    assert {d["file_name"] for d in load_json(os.path.join(out, "detections.json"))}.isdisjoint(names)
    assert run_stream.main(common + ["--input", good, "--output", clean] + opts) == 0
    assert_same_memory(os.path.join(out, "memory.pth"), os.path.join(clean, "memory.pth"))
    assert run_stream.main(["--input", folder, "--read-only"]) == 0  # the check of a recording, without a model
    read = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert read["frames"] == 40 and read["skipped"] == summary["skipped"]


def test_on_bad_frame_stop_saves_what_it_has_and_names_the_frame(broken_walk, opts, tmp_path, capsys):
    folder, _, names = broken_walk
    out = str(tmp_path / "stopped")
    capsys.readouterr()
    assert run_stream.main(["--config-file", MEMORY_CONFIG, "--input", folder, "--output", out, "--no-video",
                            "--no-overlays", "--on-bad-frame", "stop"] + opts) == 1
    assert f"stopped at frame 5 of 40, {names[0]} (unreadable_image)" in capsys.readouterr().err
    summary = load_json(os.path.join(out, "summary.json"))
    assert summary["frames"] == 4 and "stopped" in summary and os.path.isfile(os.path.join(out, "memory.pth"))
    assert {d["image_id"] for d in load_json(os.path.join(out, "detections.json"))} <= {1, 2, 3, 4}


def test_a_frame_the_predictor_refuses_is_skipped_as_invalid(walk, opts, tmp_path):
    stream = open_stream(walk)
    elongated = dataclasses.replace(stream.frames[1], name="elongated", loader=lambda: (
        np.zeros((1, 200, 3), np.uint8), np.ones((1, 200), np.float32)))  # too thin for the model's input size
    stream = RecordedStream("tum", stream.source, [stream.frames[0], elongated, stream.frames[2]], stream.classes)
    predictor = EmbodiedPredictor(load_config(MEMORY_CONFIG, opts))
    summary = run_stream_api(predictor, stream, str(tmp_path / "out"), video=False, overlays=False, progress=False)
    assert summary["skipped"] == {"invalid_frame": 1} and summary["frames"] == 2
    assert predictor._frame_index == {"walk": 2}
    with pytest.raises(RunStopped, match="stopped at frame 2 of 3, elongated .invalid_frame.: elongated: rgb of "
                                         "1x200 pixels") as stopped:
        run_stream_api(predictor, stream, str(tmp_path / "out2"), video=False, overlays=False, progress=False,
                       on_bad_frame="stop")
    assert stopped.value.exit_code == 1


def test_poses_and_intrinsics_a_frame_cannot_have():
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 2.0, 3.0]
    assert pose_problem(pose) is None and intrinsics_problem([[500, 0, 320], [0, 500, 240], [0, 0, 1]]) is None
    mirrored, scaled, bottom, nan = pose.copy(), pose.copy(), pose.copy(), pose.copy()
    mirrored[0, 0] = -1.0
    scaled[:3, :3] *= 1.1
    bottom[3, 0] = 0.5
    nan[1, 3] = np.nan
    assert "determinant -1" in pose_problem(mirrored)
    assert "not orthonormal" in pose_problem(scaled)
    assert "last row" in pose_problem(bottom)
    assert "non-finite" in pose_problem(nan) and "not 4 x 4" in pose_problem(np.eye(3))
    assert "non-finite" in intrinsics_problem([[np.inf, 0, 320], [0, 500, 240], [0, 0, 1]])
    assert "not positive" in intrinsics_problem([[0, 0, 320], [0, 500, 240], [0, 0, 1]])
    frame = StreamFrame("f", "s", 0, 0, np.eye(3), pose, loader=lambda: (np.zeros((4, 4), np.uint8), np.zeros((4, 4))))
    with pytest.raises(BadFrame, match=r"f: the image is \(4, 4\), not H x W x 3") as bad:
        load_checked(frame)
    assert bad.value.kind == "image_shape"
    with pytest.raises(BadFrame, match="f: the intrinsics have focal lengths") as bad:
        load_checked(dataclasses.replace(frame, intrinsics=np.zeros((3, 3))))
    assert bad.value.kind == "bad_intrinsics"


def test_a_resumed_run_refuses_another_detector_and_goes_on_with_its_own(broken_walk, opts, weights, tmp_path):
    folder, _, names = broken_walk
    mine = str(tmp_path / "mine.pth")
    shutil.copyfile(weights, mine)
    own = [mine if value == weights else value for value in opts]
    out = str(tmp_path / "run")
    args = ["--config-file", MEMORY_CONFIG, "--input", folder, "--output", out, "--no-video", "--no-overlays",
            "--on-bad-frame", "stop", "--autosave-every", "2"]
    assert run_stream.main(args + own) == 1  # stopped at frame 5 (unreadable), a checkpoint after frame 4
    saved = read_checkpoint(out)["weights"]
    assert saved["path"] == os.path.abspath(mine) and len(saved["sha256"]) == 64
    original = open(mine, "rb").read()
    torch.manual_seed(1)  # the file retrained (or replaced) in place: other bytes at the same path
    torch.save({"model": build_model(load_config(MEMORY_CONFIG, SMALL)).state_dict()}, mine)
    with pytest.raises(ValueError, match=r"checkpoint.pth: the run was checkpointed with MODEL.WEIGHTS .*mine.pth, "
                                         rf"sha256 {saved['sha256'][:12]}, and this one has .*start a new run"):
        run_stream.main(["--resume", out])
    open(mine, "wb").write(original)
    moved = str(tmp_path / "moved.pth")
    os.replace(mine, moved)  # the same bytes elsewhere: the same detector
    args_file = os.path.join(out, "run_args.json")
    run_args = json.load(open(args_file))
    run_args["argv"] = [moved if value == mine else value for value in run_args["argv"]]
    json.dump(run_args, open(args_file, "w"))
    assert run_stream.main(["--resume", out]) == 1  # goes on, and stops at the same unreadable frame again
    assert load_json(os.path.join(out, "summary.json"))["resumed_at"] == 4


def test_which_detectors_a_run_checkpoint_takes_for_its_own():
    from detic_memory.runtime.run_checkpoint import weights_problem

    def record(path="", sha=None, seed=0):
        return {"path": path, "sha256": sha, "seed": seed}

    assert weights_problem(record(), record()) is None  # untrained, the same seed: the same model
    assert "initialised from seed 0" in weights_problem(record(), record(seed=3))
    assert weights_problem(record("/a.pth", "f" * 64), record("/b.pth", "f" * 64)) is None  # moved
    assert "sha256 ffffffffffff" in weights_problem(record("/a.pth", "f" * 64), record("/a.pth", "e" * 64))
    assert "no weights" in weights_problem(record(), record("/a.pth", "f" * 64))
    assert weights_problem(record("https://x/m.pth"), record("https://x/m.pth")) is None  # a URL, as given


def test_untrained_runs_repeat_and_frames_larger_than_the_cap_are_skipped_and_counted(walk, tmp_path):
    flags = ["--config-file", MEMORY_CONFIG, "--input", walk, "--no-video", "--no-overlays", "--max-frames", "4"]
    untrained = ["MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.MEMORY.SCORE_THRESH",
                 "0.0"] + SMALL
    runs = [str(tmp_path / name) for name in ("a", "b")]
    for out in runs:
        assert run_stream.main(flags + ["--output", out] + untrained) == 0
    assert load_json(os.path.join(runs[0], "detections.json")) == load_json(os.path.join(runs[1], "detections.json"))
    assert_same_memory(os.path.join(runs[0], "memory.pth"), os.path.join(runs[1], "memory.pth"))
    assert load_json(os.path.join(runs[0], "summary.json"))["frames_over_capacity"] == 0
    # every frame of the walk views floor and walls: more than 1 cell. With ON_FULL evict each is detected, not
    # written, and counted; the run goes on to the end
    capped = str(tmp_path / "capped")
    assert run_stream.main(flags + ["--output", capped] + untrained + ["MODEL.MEMORY.MAX_CELLS", "1",
                                                                        "MODEL.MEMORY.ON_FULL", "evict"]) == 0
    summary = load_json(os.path.join(capped, "summary.json"))
    assert summary["frames"] == 4 and summary["frames_over_capacity"] == 4
    assert load_json(os.path.join(capped, "detections.json")) == load_json(os.path.join(runs[0], "detections.json"))
    assert all(len(s["keys"]) == 0 for s in _states(os.path.join(capped, "memory.pth")).values())
    # ON_FULL error: the first frame stops the run with the error, the outputs so far written
    full = str(tmp_path / "full")
    assert run_stream.main(flags + ["--output", full] + untrained + ["MODEL.MEMORY.MAX_CELLS", "1",
                                                                      "MODEL.MEMORY.ON_FULL", "error"]) == 1
    summary = load_json(os.path.join(full, "summary.json"))
    assert summary["frames"] == 0 and "MODEL.MEMORY.MAX_CELLS" in summary["stopped"]


@pytest.mark.slow
def test_a_long_run_streams_its_results_to_disk_equal_to_results_kept_in_ram_and_its_ram_stays_flat(walk, opts,
                                                                                                      tmp_path):
    """300 frames (the walk looped), the memory's cap reached and evicting all along: the files run_stream
    assembles from its journal equal what the same frames' results give when kept in lists and scored in RAM
    (pycocotools' AP50, the object-recall task), and the Python memory the run holds does not grow with its
    frames (allocations traced, not timed)."""
    import tracemalloc

    from detic_memory.data.coco_results import CocoDetections
    from detic_memory.evaluation.embodied_ap50 import evaluate_ap50
    from detic_memory.evaluation.object_recall import object_recall
    from detic_memory.runtime.stream_runner import StreamRun, detection_records

    base = open_stream(walk)
    frames = [dataclasses.replace(f, name=f"{k}/{f.name}") for k in range(13) for f in base.frames][:300]
    stream = RecordedStream("tum", base.source, frames, base.classes)
    capped = opts + ["MODEL.MEMORY.MAX_CELLS", "150", "MODEL.MEMORY.ON_FULL", "evict"]
    predictor = EmbodiedPredictor(load_config(MEMORY_CONFIG, capped))
    held, out = [], str(tmp_path / "run")
    step = StreamRun.step

    def traced_step(self, n, frame):
        result = step(self, n, frame)
        held.append(tracemalloc.get_traced_memory()[0])
        return result

    tracemalloc.start()
    try:
        StreamRun.step = traced_step
        summary = run_stream_api(predictor, stream, out, video=False, overlays=False, progress=False,
                                 recall_episode_length=20)
    finally:
        StreamRun.step = step
        tracemalloc.stop()
    state = predictor.memory_store.get("walk")
    assert state.num_cells <= 150 and state.cells_evicted > 0  # the cap reached, evicting
    assert summary["frames"] == 300 and summary["detections"] >= 300 * 10
    growth = held[-1] - held[59]  # Python memory held after frame 300 against after frame 60
    assert growth < 256 * 1024, growth  # kept in lists, 240 frames' results would be megabytes

    # the same frames, their results kept in RAM and scored there
    reference = EmbodiedPredictor(load_config(MEMORY_CONFIG, capped))
    results, coco, truth = [], CocoDetections(list(base.classes), f"detections of run_stream on {base.source}"), []
    for n, frame in enumerate(frames):
        rgb, depth = load_checked(frame)
        instances = reference(rgb, depth, frame.intrinsics, frame.pose, stream_id="walk",
                              episode_id=frame.episode_id).to("cpu")
        boxes, scores, classes, mine = detection_records(instances, {"image_id": n + 1, "file_name": frame.name})
        results += mine
        coco.add(n + 1, frame.name, rgb.shape[0], rgb.shape[1], instances)
        truth.append({"boxes": boxes, "scores": scores, "classes": classes, "gt_boxes": frame.gt_boxes,
                      "gt_classes": frame.gt_classes})
    assert load_json(os.path.join(out, "detections.json")) == results
    assert load_json(os.path.join(out, "detections_coco.json")) == json.loads(json.dumps(coco.as_dict()))
    recall = object_recall(truth, num_classes=len(base.classes), episode_length=20)
    assert load_json(os.path.join(out, "recall.json")) == json.loads(json.dumps(dict(recall, classes=base.classes)))
    images, detections = [], []
    for n, r in enumerate(truth):
        images.append({"eval_id": n, "height": 1, "width": 1, "episode_number": 1, "annotations": [
            {"bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "category_id": int(c)}
            for b, c in zip(np.asarray(r["gt_boxes"], np.float64).reshape(-1, 4), r["gt_classes"])]})
        detections += [{"eval_id": n, "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "score": float(s),
                        "category_id": int(c)} for b, s, c in zip(r["boxes"], r["scores"], r["classes"])]
    ap = evaluate_ap50(images, detections, list(base.classes), stages=())["AP50"]
    assert summary["ap50"] == round(ap, 3)
