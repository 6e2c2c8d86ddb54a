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
- ``run.mp4`` (or ``run.gif`` where no MP4 encoder works): the frames beside the memory map as it grows;
- ``memory_map.png``: the memory drawn as a semantic map (the paper's Fig. 5: each cell the class whose text
  embedding is nearest its mean feature) with a legend;
- ``map/``: for an object memory, the map at the end in files a robot uses
  (:func:`~detic_memory.engine.maps.export_memory_map`): ``map.pgm`` + ``map.yaml`` (ROS ``map_server``),
  ``semantic_map.png``, ``cells.npz``, ``objects.json``, ``objects.ply``;
- ``memory.pth``: the memory at the end (load it for the next visit);
- ``recall.json``: the object-recall task (:mod:`~detic_memory.evaluation.object_recall`), when the stream has
  ground truth;
- ``summary.json``: frames, seconds, frames per second, what was written, and for a stream that leaves frames out
  (a ROS bag: frames without a depth partner or a pose) the counts it skipped (``skipped``).
"""
import os
import time
from itertools import islice
from typing import Dict, List, Optional

import numpy as np
import torch

from ..data.coco_results import CocoDetections
from ..data.streams import RecordedStream
from ..evaluation.embodied_ap50 import evaluate_ap50
from ..evaluation.object_recall import object_recall
from ..io import atomic_write_json
from ..modeling.object_embeddings import text_embeddings
from ..predictor import EmbodiedPredictor
from ..semantic_map import OBJECT_MEMORY_KINDS
from ..visualization import add_title, draw_instances, legend_image, memory_cell_classes, semantic_map_image
from ..vocabulary import Vocabulary, dataset_class_names
from .maps import export_memory_map, has_semantic_map

__all__ = ["run_stream", "VideoWriter"]

PANEL_HEIGHT = 240


def _fit(picture: np.ndarray, height: int, width: Optional[int] = None) -> np.ndarray:
    """``picture`` scaled to ``height`` rows, keeping its aspect (enlarged: nearest; shrunk: box filter, so text
    stays legible), then padded (black) to ``width``."""
    from PIL import Image

    h, w = picture.shape[:2]
    new_h, new_w = height, max(1, int(round(w * height / h)))
    if width is not None and new_w > width:
        new_h, new_w = max(1, int(round(h * width / w))), width
    resample = Image.NEAREST if new_h >= h else Image.BOX
    out = np.asarray(Image.fromarray(picture).resize((new_w, new_h), resample))
    width = width or new_w
    canvas = np.zeros((height, width, 3), dtype=np.uint8)
    canvas[: out.shape[0], : out.shape[1]] = out
    return canvas


class VideoWriter:
    """Frames (H x W x 3 uint8, all one size) to an MP4 (OpenCV's encoder) or, where none opens, an animated GIF."""

    def __init__(self, stem: str, fps: float = 10.0):
        self.stem, self.fps = stem, fps
        self._mp4 = None
        self._gif: List[np.ndarray] = []
        self.path: Optional[str] = None

    def add(self, frame: np.ndarray) -> None:
        if self._mp4 is None and not self._gif and self.path is None:
            self._open(frame.shape[1], frame.shape[0])
        if self._mp4 is not None:
            self._mp4.write(np.ascontiguousarray(frame[:, :, ::-1]))
        else:
            self._gif.append(frame)

    def _open(self, width: int, height: int) -> None:
        try:
            import cv2

            writer = cv2.VideoWriter(self.stem + ".mp4", cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (width, height))
            if writer.isOpened():
                self._mp4, self.path = writer, self.stem + ".mp4"
                return
            writer.release()
        except ImportError:
            pass
        self.path = self.stem + ".gif"

    def close(self) -> Optional[str]:
        if self._mp4 is not None:
            self._mp4.release()
        elif self._gif:
            from PIL import Image

            frames = [Image.fromarray(f) for f in self._gif]
            tmp = self.path + ".tmp"
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / self.fps), loop=0)
            os.replace(tmp, self.path)
        return self.path


def _memory_map(predictor, stream_id) -> Optional[tuple]:
    """(cells, labels) on the CPU of the stream's memory drawn as classes (the explicit memory's own labels, Eq. 11-12;
    an implicit object memory's cells the class nearest their mean feature), or None when it has none (yet, or at
    all). The state is read where it lives, not moved."""
    store = getattr(predictor, "memory_store", None)
    if store is None or stream_id not in store:
        return None
    state = store.get(stream_id)
    memory = predictor.model.memory
    text = text_embeddings(predictor.model.roi_heads)
    if memory.kind not in OBJECT_MEMORY_KINDS or text is None:  # no object features: the seen cells only
        cells = state.cells().cpu()
        return cells, torch.full((len(cells),), -1, dtype=torch.long)
    if memory.kind == "explicit_object":
        return state.cells().cpu(), memory.cell_labels(state).cpu()
    cells, labels = memory_cell_classes(state, text.detach())
    return cells.cpu(), labels.cpu()


def _class_names(predictor, stream: RecordedStream) -> List[str]:
    """The run's class names: the predictor's run-time vocabulary, else the stream's classes when there are as many
    as the model's, else the config's test dataset's (``class k`` when unnamed)."""
    if getattr(predictor, "class_names", None):
        return list(predictor.class_names)
    n = int(predictor.cfg.MODEL.ROI_HEADS.NUM_CLASSES)
    return list(stream.classes) if len(stream.classes) == n else dataset_class_names(predictor.cfg, n)


def _in_truth_classes(frame: dict, to_truth: np.ndarray) -> dict:
    """A frame's detections with their classes as the ground truth's indices (``to_truth``: the run's class index ->
    the ground truth's, -1 for a class it does not have: those detections are dropped)."""
    classes = to_truth[frame["classes"]]
    keep = classes >= 0
    return dict(frame, boxes=frame["boxes"][keep], scores=frame["scores"][keep], classes=classes[keep])


def _ap50(recall_frames, names) -> Optional[float]:
    """AP50 (percent, COCO at IoU 0.5) of the run's detections on the stream's ground truth."""
    images, detections = [], []
    for n, r in enumerate(recall_frames):
        gt = r["gt_boxes"]
        images.append({"eval_id": n, "height": 1, "width": 1, "episode_number": 1, "annotations": [
            {"bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "category_id": int(c)}
            for b, c in zip(gt, r["gt_classes"])]})
        detections += [{"eval_id": n, "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "score": float(s),
                        "category_id": int(c)} for b, s, c in zip(r["boxes"], r["scores"], r["classes"])]
    ap = evaluate_ap50(images, detections, names, stages=())["AP50"]
    return None if ap != ap else round(ap, 3)


def run_stream(predictor, stream: RecordedStream, output: str, stream_id=None,
               video: bool = True, overlays: bool = True, max_frames: int = 0, recall_episode_length: int = 100,
               progress: bool = True, say=print) -> Dict:
    """Run ``predictor`` over ``stream`` (every frame, or the first ``max_frames``, in the order iterating it gives:
    a stream read lazily, such as a ROS bag's, is read once); write the outputs listed in the
    module's documentation under ``output``; return the summary. ``stream_id``: the memory every frame reads and
    writes (default: each frame's scene id); name the place, and load the memory of an earlier visit into the
    predictor under that id, to continue it. ``predictor``: an :class:`EmbodiedPredictor`, or a
    :class:`~detic_memory.predictor.BasePredictor` (no memory: no memory map or file)."""
    has_memory = isinstance(predictor, EmbodiedPredictor)
    os.makedirs(output, exist_ok=True)
    if overlays:
        os.makedirs(os.path.join(output, "overlays"), exist_ok=True)
    names = _class_names(predictor, stream)
    total = min(len(stream), max_frames) if max_frames else len(stream)
    if not total:
        raise ValueError(f"{stream.source}: the stream has no frames")
    writer = VideoWriter(os.path.join(output, "run")) if video else None
    # boxes drawn: those the memory would write (tau_s), or the paper's 0.3 for a model without memory
    min_score = float(predictor.cfg.MODEL.MEMORY.SCORE_THRESH) if has_memory else 0.3
    results, recall_frames, seen_classes = [], [], set()
    coco = CocoDetections(names, description=f"detections of run_stream on {stream.source}")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="run stream", unit="frame")
    start = time.perf_counter()
    detect_seconds = 0.0
    count, last_scene = 0, None
    for n, frame in enumerate(islice(stream, total)):
        rgb, depth = frame.load()
        count, last_scene = n + 1, frame.scene_id
        sid = stream_id if stream_id is not None else frame.scene_id
        t0 = time.perf_counter()
        instances = predictor(rgb, depth, frame.intrinsics, frame.pose, stream_id=sid, episode_id=frame.episode_id)
        detect_seconds += time.perf_counter() - t0
        instances = instances.to("cpu")
        boxes = instances.pred_boxes.tensor.numpy().astype(np.float64)
        scores = instances.scores.numpy().astype(np.float64)
        classes = instances.pred_classes.numpy().astype(np.int64)
        xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
        results += [{"image_id": n + 1, "file_name": frame.name, "category_id": int(c) + 1,
                     "bbox": [round(float(v), 2) for v in b], "score": round(float(s), 5)}
                    for b, c, s in zip(xywh, classes, scores)]
        coco.add(n + 1, frame.name, rgb.shape[0], rgb.shape[1], instances)
        if frame.gt_boxes is not None:
            recall_frames.append({"boxes": boxes, "scores": scores, "classes": classes,
                                  "gt_boxes": frame.gt_boxes, "gt_classes": frame.gt_classes})
        if overlays or writer is not None:
            picture = draw_instances(rgb, instances, names, min_score=min_score, title=f"{n + 1}/{total} {frame.name}")
            if overlays:
                from PIL import Image

                Image.fromarray(picture).save(os.path.join(output, "overlays", f"{n:06d}.jpg"), quality=90)
            if writer is not None:
                drawn = _memory_map(predictor, sid)
                panel = _fit(picture, PANEL_HEIGHT)
                if drawn is not None:
                    cells, labels = drawn
                    seen_classes.update(labels[labels >= 0].tolist())
                    map_panel = _fit(semantic_map_image(cells, labels), PANEL_HEIGHT, PANEL_HEIGHT)
                else:
                    map_panel = np.zeros((PANEL_HEIGHT, PANEL_HEIGHT, 3), dtype=np.uint8)
                writer.add(np.concatenate([panel, map_panel], axis=1))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(fps=f"{(n + 1) / max(time.perf_counter() - start, 1e-9):.2f}")
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - start
    summary = {"source": stream.source, "kind": stream.kind, "frames": count, "seconds": round(seconds, 3),
               "frames_per_second": round(count / max(seconds, 1e-9), 3),
               "detector_frames_per_second": round(count / max(detect_seconds, 1e-9), 3),
               "detections": len(results), "written": {}}
    skipped = getattr(stream, "skipped", None)
    if skipped is not None:
        summary["skipped"] = {k: int(v) for k, v in skipped.items()}
    atomic_write_json(os.path.join(output, "detections.json"), results)
    summary["written"]["detections"] = "detections.json"
    coco.write(os.path.join(output, "detections_coco.json"))
    summary["written"]["detections_coco"] = "detections_coco.json"
    last_sid = stream_id if stream_id is not None else last_scene
    drawn = _memory_map(predictor, last_sid)
    if drawn is not None:
        from PIL import Image

        cells, labels = drawn
        picture = add_title(semantic_map_image(cells, labels), f"memory of {last_sid}")
        key = legend_image(names, labels[labels >= 0].tolist(), picture.shape[1])
        path = os.path.join(output, "memory_map.png")
        Image.fromarray(np.concatenate([picture, key], axis=0)).save(path + ".tmp.png")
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
        summary["written"]["video"] = os.path.basename(writer.close())
    vocabulary = getattr(predictor, "vocabulary", None)
    summary["vocabulary"] = vocabulary.describe() if vocabulary is not None else {"names": names, "source": "config"}
    # ground truth is in the stream's classes: scored when the run's vocabulary names all of them (by name; detections
    # of the vocabulary's other classes are left out of the scores)
    truth_names = list(stream.classes)
    to_truth = np.array([truth_names.index(n) if n in truth_names else -1 for n in names], dtype=np.int64)
    comparable = vocabulary is None or (bool(truth_names) and set(truth_names) <= set(names))
    if recall_frames and not comparable:
        summary["ground_truth"] = (f"not evaluated: the run's vocabulary does not name all {len(truth_names)} of "
                                   "the stream's classes")
    if recall_frames and len(recall_frames) == count and comparable:
        if vocabulary is not None:
            recall_frames = [_in_truth_classes(r, to_truth) for r in recall_frames]
            names = truth_names
        recall = object_recall(recall_frames, num_classes=len(names), episode_length=recall_episode_length)
        recall["classes"] = names
        atomic_write_json(os.path.join(output, "recall.json"), recall)
        summary["written"]["recall"] = "recall.json"
        summary["recall"] = {k: recall["overall"][k] for k in ("precision", "recall", "accuracy")}
        summary["ap50"] = _ap50(recall_frames, names)
    atomic_write_json(os.path.join(output, "summary.json"), summary)
    return summary
