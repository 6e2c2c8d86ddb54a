"""Run :class:`~detic_memory.EmbodiedPredictor` over a recorded RGB-D stream and write what a robot user wants to see
(``tools/run_stream.py``).

Outputs under the output folder:

- ``detections.json``: COCO results (``image_id`` = position in the stream + 1, ``file_name``, ``category_id`` =
  class index + 1, ``bbox`` XYWH, ``score``);
- ``detections_coco.json``: the same detections as a full COCO file (``images`` with the frames' ids, file names and
  sizes, ``categories``, ``annotations`` with ``score``, and ``segmentation`` RLE where the model predicts masks;
  :class:`~detic_memory.data.coco_results.CocoDetections`), which ``pycocotools.coco.COCO`` loads;
- ``overlays/<position>.jpg``: each frame with its detections (boxes, masks where the model predicts them, class
  names, scores) drawn by detectron2's ``Visualizer``;
- ``run.mp4`` (or ``run.gif`` where no MP4 encoder works): the frames beside the memory map as it grows, in parts of
  ``video_part_frames`` frames (``run_part0002.mp4``, ...; each finished when full, so a kill loses one part at
  most, and a GIF part holds no more frames than that in memory);
- ``memory_map.png``: the memory drawn as a semantic map (the paper's Fig. 5: each cell the class whose text
  embedding is nearest its mean feature) with a legend;
- ``map/``: for an object memory, the map at the end in files a robot uses
  (:func:`~detic_memory.maps.memory_maps.export_memory_map`): ``map.pgm`` + ``map.yaml`` (ROS ``map_server``),
  ``semantic_map.png``, ``cells.npz``, ``objects.json``, ``objects.ply``;
- ``memory.pth``: the memory at the end (load it for the next visit);
- ``recall.json``: the object-recall task (:mod:`~detic_memory.evaluation.object_recall`), when the stream has
  ground truth;
- ``summary.json``: frames run (``frames``) and read (``frames_read``: with the skipped ones), seconds, frames per
  second, what was written, the frames skipped by reason (``skipped``: a bag's frames without a depth partner or a
  pose, and the frames that could not be used, by :data:`~detic_memory.data.streams.BAD_FRAME_KINDS` kind or
  ``invalid_frame``), the frames detected but left out of the memory for viewing more cells than
  ``MODEL.MEMORY.MAX_CELLS`` with ``ON_FULL evict`` (``frames_over_capacity``), and for a run that stopped before the
  end why (``stopped``) or for a resumed one where it resumed (``resumed_at``);
- ``run_args.json`` (``tools/run_stream.py``): the run's arguments and working folder, for ``--resume``;
- ``checkpoint/`` while a run is not finished: ``frames.jsonl``, the journal, one JSON line per frame run (its
  detections, COCO image and annotations, and the detections and ground truth the scores at the end need), appended
  as the run goes: the run keeps counts, not its results, and at the end ``detections.json``,
  ``detections_coco.json``, ``recall.json`` and the AP50 (:class:`~detic_memory.evaluation.streamed_ap50.StreamedAP50`,
  pycocotools' figure) are written from the journal read back one line at a time, so a run of days holds no more of
  its results in RAM at its end than at its start. With autosaves, also ``checkpoint.pth``, the last save: the memory of every stream with its episode, the
  predictor's frame counters, the states of the model's random generators, the position in the stream, the counts
  and seconds so far, the video files written, the journal's length at the save, and the detector it ran with
  (``MODEL.WEIGHTS``' path and SHA-256, or with no weights the seed the model was initialised from): a resumed
  run with another detector is refused. The journal is on disk before
  the checkpoint naming its length replaces the last one (one atomic rename), so a crash at any point leaves the
  last checkpoint whole; a resumed run cuts the journal to that length, rebuilds the results from it and goes on
  with the next frame, and the memory and outputs it ends with are those of the run never interrupted (bit for bit,
  on the same device and threads). The overlays written stay (those after the checkpoint are written again, the
  same); the video of the frames after it is ``run_resumed_at_<frames done>.mp4`` (``.gif``), the parts listed in
  ``summary.json`` (``video_parts``): a video cut by a kill may be unplayable (an MP4 is finished, a GIF written,
  on close), one of a run stopped by SIGINT / SIGTERM or a bad frame is closed. The folder is removed when the run
  finishes (or stops without autosaves: there is nothing to resume from).
"""
import os
import shutil
import signal
import sys
import threading
import time
from itertools import islice
from typing import Dict, List, Optional

import numpy as np

from ..data.coco_results import frame_records, write_coco_file, write_json_list
from ..data.streams import BadFrame, RecordedStream, load_checked
from ..evaluation.object_recall import object_recall
from ..evaluation.streamed_ap50 import StreamedAP50
from ..io import atomic_write, atomic_write_json
from ..maps.memory_maps import export_memory_map, has_semantic_map, stream_cell_classes
from ..memory import MemoryCapacityError
from ..modeling.object_embeddings import text_embeddings
from ..visualization import draw_instances, map_picture
from ..vocabulary import Vocabulary, dataset_class_names
from .predictor import EmbodiedPredictor, construction_seed
from .run_checkpoint import (
    JOURNAL_FILE,
    RunJournal,
    RunStopped,
    checkpoint_folder,
    read_checkpoint,
    truth_frame,
    truth_record,
    weights_problem,
    weights_record,
    write_checkpoint,
)
from .video import PANEL_HEIGHT, VideoWriter, fit_picture, memory_panel

__all__ = ["run_stream", "StreamRun", "detection_records", "class_names", "VideoWriter", "RunStopped", "read_checkpoint", "checkpoint_folder", "ON_BAD_FRAME"]

ON_BAD_FRAME = ("skip", "stop")


def detection_records(instances, image: Dict) -> tuple:
    """(boxes N x 4 XYXY, scores N, classes N as NumPy; the COCO result records of ``detections.json``) of one frame's
    detections on the CPU: each record ``image``'s keys, then ``category_id`` (class index + 1), ``bbox`` (XYWH,
    pixels, 2 decimals) and ``score`` (5 decimals)."""
    boxes = instances.pred_boxes.tensor.numpy().astype(np.float64)
    scores = instances.scores.numpy().astype(np.float64)
    classes = instances.pred_classes.numpy().astype(np.int64)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
    records = [{**image, "category_id": int(c) + 1, "bbox": [round(float(v), 2) for v in b],
                "score": round(float(s), 5)} for b, c, s in zip(xywh, classes, scores)]
    return boxes, scores, classes, records


def class_names(predictor, stream_classes=()) -> List[str]:
    """The run's class names: the predictor's run-time vocabulary, else the stream's classes when there are as many
    as the model's, else the config's test dataset's (``class k`` when unnamed)."""
    if getattr(predictor, "class_names", None):
        return list(predictor.class_names)
    n = int(predictor.cfg.MODEL.ROI_HEADS.NUM_CLASSES)
    return list(stream_classes) if len(stream_classes) == n else dataset_class_names(predictor.cfg, n)


def _in_truth_classes(frame: dict, to_truth: np.ndarray) -> dict:
    """A frame's detections with their classes as the ground truth's indices (``to_truth``: the run's class index ->
    the ground truth's, -1 for a class it does not have: those detections are dropped)."""
    classes = to_truth[frame["classes"]]
    keep = classes >= 0
    return dict(frame, boxes=frame["boxes"][keep], scores=frame["scores"][keep], classes=classes[keep])


def _frame_counter(predictor, stream_id) -> int:
    """How many frames of ``stream_id`` went into the model (an EmbodiedPredictor counts them; 0 otherwise)."""
    return getattr(predictor, "_frame_index", {}).get(stream_id, 0)


def _over_capacity(predictor, stream_id) -> tuple:
    """The memory state of ``stream_id`` (None before its first frame) and how many frames it left out for viewing
    more cells than ``MODEL.MEMORY.MAX_CELLS`` (``ON_FULL evict``; 0 for a memory without the count)."""
    store = getattr(getattr(predictor, "model", None), "memory_store", None)
    if store is None or stream_id not in store.stream_ids:
        return None, 0
    state = store.get(stream_id)
    return state, int(getattr(state, "frames_over_capacity", 0))


def run_stream(predictor, stream: RecordedStream, output: str, stream_id=None,
               video: bool = True, overlays: bool = True, max_frames: int = 0, recall_episode_length: int = 100,
               progress: bool = True, say=print, autosave_every: int = 0, on_bad_frame: str = "skip",
               video_part_frames: int = 1000,
               resume: Optional[Dict] = None) -> Dict:
    """Run ``predictor`` over ``stream`` (every frame, or the first ``max_frames``, in the order iterating it gives:
    a stream read lazily, such as a ROS bag's, is read once); write the outputs listed in the
    module's documentation under ``output``; return the summary. ``stream_id``: the memory every frame reads and
    writes (default: each frame's scene id); name the place, and load the memory of an earlier visit into the
    predictor under that id, to continue it. ``predictor``: an :class:`EmbodiedPredictor`, or a
    :class:`~detic_memory.runtime.predictor.BasePredictor` (no memory: no memory map or file).

    ``on_bad_frame``: a frame that cannot be used (:func:`~detic_memory.data.streams.load_checked`'s kinds, or
    ``invalid_frame``: the predictor refused its input) is ``"skip"``-ped (one warning line on stderr, counted by kind
    in the summary's ``skipped``; nothing of it reaches the memory), or ``"stop"``-s the run: the outputs so far are
    written and :class:`RunStopped` (exit code 1) names the frame. A frame the memory has no room for
    (``MODEL.MEMORY.ON_FULL error``: :class:`~detic_memory.memory.MemoryCapacityError`) stops the run the same way,
    the memory as it was before the frame.

    ``autosave_every``: every that many frames of the stream (skipped ones too) a checkpoint is saved, and on SIGINT
    or SIGTERM the run saves one after the frame in progress, writes its outputs so far and raises
    :class:`RunStopped` (exit code 128 + the signal's; a second signal exits at once). ``resume``: a checkpoint
    (:func:`read_checkpoint`) of this run, the predictor built as it was: the run goes on after its last frame."""
    return StreamRun(predictor, stream, output, stream_id=stream_id, video=video, overlays=overlays,
                     video_part_frames=video_part_frames,
                     max_frames=max_frames, recall_episode_length=recall_episode_length, progress=progress,
                     autosave_every=autosave_every, on_bad_frame=on_bad_frame, resume=resume).run()


class StreamRun:
    """One run of :func:`run_stream`, step by step: :meth:`restore` (a resumed run's results and predictor state),
    :meth:`run` (each frame through :meth:`step`: :meth:`detect`, then :meth:`record` and :meth:`draw`, or a
    skipped frame counted; :meth:`save` every ``autosave_every`` frames), and the outputs at the end
    (:func:`_finish`)."""

    def __init__(self, predictor, stream: RecordedStream, output: str, stream_id=None, video: bool = True,
                 overlays: bool = True, max_frames: int = 0, recall_episode_length: int = 100, progress: bool = True,
                 autosave_every: int = 0, on_bad_frame: str = "skip", resume: Optional[Dict] = None,
                 video_part_frames: int = 1000):
        if on_bad_frame not in ON_BAD_FRAME:
            raise ValueError(f"on_bad_frame={on_bad_frame!r}: expected one of {ON_BAD_FRAME}")
        if autosave_every < 0:
            raise ValueError(f"autosave_every={autosave_every}: expected 0 (no checkpoints) or a number of frames")
        self.predictor, self.stream, self.output, self.stream_id = predictor, stream, output, stream_id
        self.overlays, self.recall_episode_length, self.progress = overlays, recall_episode_length, progress
        self.autosave_every, self.on_bad_frame = autosave_every, on_bad_frame
        self.has_memory = isinstance(predictor, EmbodiedPredictor)
        os.makedirs(output, exist_ok=True)
        if overlays:
            os.makedirs(os.path.join(output, "overlays"), exist_ok=True)
        self.names = class_names(predictor, stream.classes)
        self.total = min(len(stream), max_frames) if max_frames else len(stream)
        if not self.total:
            raise ValueError(f"{stream.source}: the stream has no frames")
        self.folder = checkpoint_folder(output)
        self.seen_classes = set()
        self.description = f"detections of run_stream on {stream.source}"
        self.bad: Dict[str, int] = {}
        # what the run has done, in counts (its results are in the journal, on disk)
        self.run_so_far = {"frames": 0, "seconds": 0.0, "detect_seconds": 0.0, "last_scene": None, "videos": [],
                           "frames_over_capacity": 0, "detections": 0, "annotations": 0, "truth_frames": 0}
        self.start = 0
        self.resumed = resume is not None
        # the detector's weights (path and digest) or seed: a resumed run refuses another detector
        self.weights = weights_record(predictor.cfg, construction_seed(predictor.cfg)) \
            if autosave_every > 0 or resume is not None else None
        journal_path = os.path.join(self.folder, JOURNAL_FILE)
        if resume is not None:
            self.restore(resume, journal_path)
        elif os.path.isdir(self.folder):
            shutil.rmtree(self.folder)  # an earlier run's checkpoint, in this output folder: not this run's
        self.checkpointing = autosave_every > 0
        # every frame's results, appended as the run goes: the outputs are assembled from it at the end
        self.journal = RunJournal(journal_path, int(resume["journal_bytes"]) if resume is not None else None)
        stem = "run" if self.start == 0 else f"run_resumed_at_{self.start:06d}"
        self.writer = VideoWriter(os.path.join(output, stem), part_frames=video_part_frames) if video else None
        # boxes drawn: those the memory would write (tau_s), or the paper's 0.3 for a model without memory
        self.min_score = float(predictor.cfg.MODEL.MEMORY.SCORE_THRESH) if self.has_memory else 0.3
        self.bar = None
        self.caught: List[int] = []
        self.started = None  # when run() starts its loop

    def restore(self, resume: Dict, journal_path: str) -> None:
        """A resumed run's counts and predictor state (its results are the journal's, cut to the checkpoint's
        length)."""
        where = resume.get("path", "the checkpoint")
        stream, total = self.stream, self.total
        if resume["source"] != stream.source or resume["frames_in_stream"] != len(stream) or resume["total"] != total:
            raise ValueError(f"{where}: a run over {resume['total']} of the {resume['frames_in_stream']} frames of "
                             f"{resume['source']}; this one is over {total} of the {len(stream)} of {stream.source}")
        if resume.get("weights") is not None:
            problem = weights_problem(resume["weights"], self.weights)
            if problem is not None:
                raise ValueError(f"{where}: {problem}")
        self.start = int(resume["position"])
        run = self.run_so_far
        run.update({key: resume.get(key, run[key]) for key in run})
        run["videos"] = list(run["videos"])
        self.bad.update({k: int(v) for k, v in resume["skipped"].items()})
        self.seen_classes.update(int(c) for c in resume["seen_classes"])
        if "annotations" not in resume:  # a checkpoint without the counts: counted from its journal
            for record in RunJournal.records(journal_path, int(resume["journal_bytes"])):
                run["detections"] += len(record["detections"])
                run["annotations"] += len(record["annotations"])
                run["truth_frames"] += record["truth"] is not None
        if self.has_memory:
            self.predictor.load_run_state(resume["run_state"], source=where)

    def warn(self, message: str) -> None:
        if self.bar is not None:
            self.bar.write(message, file=sys.stderr)
        else:
            print(message, file=sys.stderr)

    def _catch_signals(self) -> Dict:
        """With checkpoints, in the main thread: SIGINT and SIGTERM noted (the run saves after the frame in progress
        and stops), a second one exits at once; returns the handlers replaced."""
        handlers = {}
        if self.checkpointing and threading.current_thread() is threading.main_thread():
            def on_signal(signum, _frame):
                if self.caught:  # a second signal: out at once (the last checkpoint stands)
                    raise SystemExit(128 + signum)
                self.caught.append(signum)

            for sig in (signal.SIGINT, signal.SIGTERM):
                handlers[sig] = signal.signal(sig, on_signal)
        return handlers

    def save(self, position: int) -> None:
        """The checkpoint after ``position`` frames: the journal on disk first, the checkpoint naming its length
        last (one atomic rename), so that a crash at any point leaves the previous checkpoint whole."""
        nbytes = self.journal.sync()
        predictor, run, writer = self.predictor, self.run_so_far, self.writer
        if self.has_memory:
            predictor.save_memory(os.path.join(self.output, "memory.pth"))
        videos = run["videos"] + ([os.path.basename(path) for path in writer.paths] if writer is not None else [])
        data = {"source": self.stream.source,
                "frames_in_stream": len(self.stream), "total": self.total, "position": position,
                "frames": run["frames"], "skipped": dict(self.bad),
                "seconds": run["seconds"] + time.perf_counter() - self.started,
                "detect_seconds": run["detect_seconds"], "last_scene": run["last_scene"],
                "frames_over_capacity": run["frames_over_capacity"], "detections": run["detections"],
                "annotations": run["annotations"], "truth_frames": run["truth_frames"],
                "seen_classes": sorted(self.seen_classes), "videos": videos, "journal_bytes": nbytes,
                "weights": self.weights,
                "run_state": predictor.run_state() if self.has_memory else None}
        write_checkpoint(self.output, data)

    def detect(self, frame, sid):
        """(rgb, instances, None) of a usable frame, or (None, None, (kind, message)) of one that cannot be used:
        a frame that does not load (:func:`load_checked`) or that the predictor refuses (``invalid_frame``)."""
        try:
            rgb, depth = load_checked(frame)
        except BadFrame as e:
            return None, None, (e.kind, str(e))
        predictor = self.predictor
        counted = _frame_counter(predictor, sid)
        over = _over_capacity(predictor, sid)
        t0 = time.perf_counter()
        try:
            instances = predictor(rgb, depth, frame.intrinsics, frame.pose, stream_id=sid,
                                  episode_id=frame.episode_id)
        except ValueError as e:
            if _frame_counter(predictor, sid) != counted:
                raise  # raised inside the model (its memory possibly written): not a refused input
            return None, None, ("invalid_frame", f"{frame.name}: {e}")
        finally:
            self.run_so_far["detect_seconds"] += time.perf_counter() - t0
        state, now = _over_capacity(predictor, sid)
        if now > (over[1] if state is over[0] else 0):  # a new episode's state counts from 0
            run = self.run_so_far
            run["frames_over_capacity"] += 1
            if run["frames_over_capacity"] == 1:
                cap = predictor.cfg.MODEL.MEMORY.MAX_CELLS
                self.warn(f"[run_stream] WARNING: {frame.name} alone views more cells than MODEL.MEMORY.MAX_CELLS="
                          f"{cap}: it is detected but not written to the memory, as every such frame "
                          "(counted in summary.json's frames_over_capacity); raise MODEL.MEMORY.MAX_CELLS or "
                          "MODEL.MEMORY.CELL_SIZE")
        return rgb, instances, None

    def record(self, n: int, frame, rgb, instances) -> None:
        """Frame ``n``'s detections, COCO records and the scores' inputs, appended to the journal."""
        run = self.run_so_far
        run["frames"] += 1
        run["last_scene"] = frame.scene_id
        boxes, scores, classes, mine = detection_records(instances, {"image_id": n + 1, "file_name": frame.name})
        image, annotations = frame_records(n + 1, frame.name, rgb.shape[0], rgb.shape[1], instances,
                                           run["annotations"] + 1)
        truth = None
        if frame.gt_boxes is not None:
            truth = truth_record(boxes, scores, classes, frame.gt_boxes, frame.gt_classes)
            run["truth_frames"] += 1
        run["detections"] += len(mine)
        run["annotations"] += len(annotations)
        self.journal.add({"n": n, "detections": mine, "image": image, "annotations": annotations, "truth": truth})

    def draw(self, n: int, frame, rgb, instances, sid) -> None:
        """Frame ``n``'s overlay and its video frame: the overlay beside the memory as it is now."""
        if not (self.overlays or self.writer is not None):
            return
        picture = draw_instances(rgb, instances, self.names, min_score=self.min_score,
                                 title=f"{n + 1}/{self.total} {frame.name}")
        if self.overlays:
            from PIL import Image

            Image.fromarray(picture).save(os.path.join(self.output, "overlays", f"{n:06d}.jpg"), quality=90)
        if self.writer is not None:
            drawn = stream_cell_classes(self.predictor, sid)
            panel = fit_picture(picture, PANEL_HEIGHT)
            if drawn is not None:
                cells, labels = drawn
                self.seen_classes.update(labels[labels >= 0].tolist())
                map_panel = memory_panel(cells, labels, self.names, float(self.predictor.cfg.MODEL.MEMORY.CELL_SIZE))
            else:
                map_panel = np.zeros((PANEL_HEIGHT, PANEL_HEIGHT, 3), dtype=np.uint8)
            self.writer.add(np.concatenate([panel, map_panel], axis=1))

    def step(self, n: int, frame) -> Optional[tuple]:
        """Frame ``n`` through the predictor, recorded and drawn; (message, exit code) when the run must stop."""
        sid = self.stream_id if self.stream_id is not None else frame.scene_id
        try:
            rgb, instances, problem = self.detect(frame, sid)
        except MemoryCapacityError as e:  # ON_FULL error: the memory is as it was; the outputs so far are written
            return f"stopped at frame {n + 1} of {self.total}, {frame.name}: {e}", 1
        if problem is not None:
            kind, message = problem
            if self.on_bad_frame == "stop":
                return f"stopped at frame {n + 1} of {self.total}, {frame.name} ({kind}): {message}", 1
            self.bad[kind] = self.bad.get(kind, 0) + 1
            self.warn(f"[run_stream] WARNING: skipped frame {n + 1} of {self.total} ({kind}): {message}")
            return None
        instances = instances.to("cpu")
        self.record(n, frame, rgb, instances)
        self.draw(n, frame, rgb, instances, sid)
        return None

    def run(self) -> Dict:
        """Every frame from the start (or the checkpoint) to the end; the outputs; the summary, or
        :class:`RunStopped` for a run that stopped."""
        start, total = self.start, self.total
        if self.progress:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=start, desc="run stream", unit="frame")
        handlers = self._catch_signals()
        self.started = time.perf_counter()
        try:
            position, saved_at, stopped = start, start if self.resumed else None, None
            for n, frame in enumerate(islice(self.stream, start, total), start):
                stopped = self.step(n, frame)
                if stopped is not None:
                    break
                position = n + 1
                if self.bar is not None:
                    self.bar.update(1)
                    self.bar.set_postfix(fps=f"{(position - start) / max(time.perf_counter() - self.started, 1e-9):.2f}")
                if self.caught:
                    stopped = (f"interrupted by {signal.Signals(self.caught[0]).name} after frame {position} of "
                               f"{total}", 128 + self.caught[0])
                    break
                if self.checkpointing and position % self.autosave_every == 0:
                    self.save(position)
                    saved_at = position
            if self.bar is not None:
                self.bar.close()
            complete = stopped is None and position >= total
            if self.checkpointing and not complete and saved_at != position:
                self.save(position)
            nbytes = self.journal.sync()
            summary = _finish(self.predictor, self.stream, self.output, self.names, self.stream_id, self.run_so_far,
                              time.perf_counter() - self.started, position, (self.journal.path, nbytes),
                              self.description, self.bad, self.writer, self.overlays, self.recall_episode_length,
                              start)
            if stopped is not None:
                summary["stopped"] = stopped[0]
            atomic_write_json(os.path.join(self.output, "summary.json"), summary)
            self.journal.close()
            if (complete or not self.checkpointing) and os.path.isdir(self.folder):
                shutil.rmtree(self.folder)  # the outputs are whole, or there is no checkpoint: nothing to resume
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
        if stopped is not None:
            saved = f"; a checkpoint after frame {position} is saved" if self.checkpointing else ""
            raise RunStopped(stopped[0] + saved, stopped[1], summary)
        return summary


def _journal_records(journal):
    """The records of ``journal`` ((path, bytes)), read one line at a time."""
    return RunJournal.records(*journal)


def _finish(predictor, stream, output, names, stream_id, run, seconds, position, journal, description, bad,
            writer, overlays, recall_episode_length, start) -> Dict:
    """Write the run's outputs (all but summary.json), read from its journal on disk as they are written, and return
    its summary."""
    has_memory = isinstance(predictor, EmbodiedPredictor)
    count = run["frames"]
    seconds = run["seconds"] + seconds
    summary = {"source": stream.source, "kind": stream.kind, "frames": count, "frames_read": position,
               "seconds": round(seconds, 3), "frames_per_second": round(count / max(seconds, 1e-9), 3),
               "detector_frames_per_second": round(count / max(run["detect_seconds"], 1e-9), 3),
               "detections": int(run["detections"]), "written": {}}
    if start:
        summary["resumed_at"] = start
    if has_memory:
        summary["frames_over_capacity"] = int(run["frames_over_capacity"])
    skipped = getattr(stream, "skipped", None)
    if skipped is not None or bad:
        summary["skipped"] = {k: int(v) for k, v in (skipped or {}).items()}
        for kind, n in bad.items():
            summary["skipped"][kind] = summary["skipped"].get(kind, 0) + n
    atomic_write(os.path.join(output, "detections.json"), lambda f: write_json_list(
        f, (d for record in _journal_records(journal) for d in record["detections"])))
    summary["written"]["detections"] = "detections.json"
    write_coco_file(os.path.join(output, "detections_coco.json"), names, description,
                    lambda: (record["image"] for record in _journal_records(journal)),
                    lambda: (a for record in _journal_records(journal) for a in record["annotations"]))
    summary["written"]["detections_coco"] = "detections_coco.json"
    last_sid = stream_id if stream_id is not None else run["last_scene"]
    drawn = stream_cell_classes(predictor, last_sid) if last_sid is not None else None
    if drawn is not None:
        from PIL import Image

        cells, labels = drawn
        picture = map_picture(cells, labels, names, float(predictor.cfg.MODEL.MEMORY.CELL_SIZE),
                              title=f"memory of {last_sid}")
        path = os.path.join(output, "memory_map.png")
        Image.fromarray(picture).save(path + ".tmp.png")
        os.replace(path + ".tmp.png", path)
        summary["written"]["memory_map"] = "memory_map.png"
    if has_memory:
        predictor.save_memory(os.path.join(output, "memory.pth"))
        summary["written"]["memory"] = "memory.pth"
    if drawn is not None and len(drawn[0]) and has_semantic_map(predictor):
        text = text_embeddings(predictor.model.roi_heads).detach()
        written = export_memory_map(predictor, last_sid, os.path.join(output, "map"), Vocabulary(names, text))
        summary["written"]["map"] = {key: os.path.relpath(path, output) for key, path in written.items()}
    if overlays:
        summary["written"]["overlays"] = "overlays/"
    if writer is not None:
        writer.close()
        parts = list(dict.fromkeys(run["videos"] + [os.path.basename(path) for path in writer.paths]))
        if parts:
            summary["written"]["video"] = parts[-1]
        if len(parts) > 1:
            summary["written"]["video_parts"] = parts
    vocabulary = getattr(predictor, "vocabulary", None)
    summary["vocabulary"] = vocabulary.describe() if vocabulary is not None else {"names": names, "source": "config"}
    # ground truth is in the stream's classes: scored when the run's vocabulary names all of them (by name; detections
    # of the vocabulary's other classes are left out of the scores)
    truth_names = list(stream.classes)
    to_truth = np.array([truth_names.index(n) if n in truth_names else -1 for n in names], dtype=np.int64)
    comparable = vocabulary is None or (bool(truth_names) and set(truth_names) <= set(names))
    truth_frames = int(run["truth_frames"])
    if truth_frames and not comparable:
        summary["ground_truth"] = (f"not evaluated: the run's vocabulary does not name all {len(truth_names)} of "
                                   "the stream's classes")
    if truth_frames and truth_frames == count and comparable:
        if vocabulary is not None:
            names = truth_names
        ap = StreamedAP50(len(names))

        def frames():  # read back one at a time, each also counted for the AP50 as it passes
            for record in _journal_records(journal):
                frame = truth_frame(record["truth"])
                if vocabulary is not None:
                    frame = _in_truth_classes(frame, to_truth)
                ap.add(frame["boxes"], frame["scores"], frame["classes"], frame["gt_boxes"], frame["gt_classes"])
                yield frame

        recall = object_recall(frames(), num_classes=len(names), episode_length=recall_episode_length)
        recall["classes"] = names
        atomic_write_json(os.path.join(output, "recall.json"), recall)
        summary["written"]["recall"] = "recall.json"
        summary["recall"] = {k: recall["overall"][k] for k in ("precision", "recall", "accuracy")}
        value = ap.ap50()
        summary["ap50"] = None if value is None else round(value, 3)
    return summary
