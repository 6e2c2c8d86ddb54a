"""The checkpoint of a stream run that autosaves (``run_stream(..., autosave_every=N)``, ``tools/run_stream.py
--autosave-every N`` / ``--resume OUT``): ``OUT/checkpoint/frames.jsonl``, a journal of each frame's results appended as
the run goes, and ``OUT/checkpoint/checkpoint.pth``, written last and atomically, naming the journal's length."""
import hashlib
import json
import os
from typing import Dict, Iterator, Optional

import numpy as np
import torch

from ..io import atomic_write

__all__ = ["CHECKPOINT_DIR", "CHECKPOINT_FILE", "JOURNAL_FILE", "RunStopped", "RunJournal", "checkpoint_folder",
           "read_checkpoint", "write_checkpoint", "truth_record", "truth_frame", "weights_record", "weights_problem"]

CHECKPOINT_DIR = "checkpoint"
CHECKPOINT_FILE = "checkpoint.pth"
JOURNAL_FILE = "frames.jsonl"
_CHECKPOINT_FORMAT = "detic_memory.run_stream.checkpoint"
_CHECKPOINT_VERSION = 1


class RunStopped(RuntimeError):
    """:func:`run_stream` stopped before the stream's end, with its outputs so far written (and, with autosaves, a
    checkpoint to resume from): a bad frame with ``on_bad_frame="stop"`` (``exit_code`` 1), or SIGINT / SIGTERM
    (``exit_code`` 128 + the signal's number). ``summary``: the run's summary (its ``stopped`` says why)."""

    def __init__(self, message: str, exit_code: int, summary: Dict):
        super().__init__(message)
        self.exit_code, self.summary = exit_code, summary


def checkpoint_folder(output: str) -> str:
    """Where the run writing ``output`` keeps its checkpoint (``checkpoint.pth``) and journal (``frames.jsonl``)."""
    return os.path.join(output, CHECKPOINT_DIR)


def read_checkpoint(output: str) -> Optional[Dict]:
    """The last checkpoint of the run writing ``output``, or None where there is none (the run finished, was not
    asked to autosave, or stopped before its first save). Its ``path`` says where it was read from."""
    path = os.path.join(checkpoint_folder(output), CHECKPOINT_FILE)
    if not os.path.isfile(path):
        return None
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # unpickling errors have many types
        raise ValueError(f"{path}: cannot be read as a run_stream checkpoint ({e})") from e
    if not isinstance(data, dict) or data.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a run_stream checkpoint (missing format '{_CHECKPOINT_FORMAT}')")
    if data.get("version") != _CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {data.get('version')!r}, expected {_CHECKPOINT_VERSION}")
    data["path"] = path
    return data


class RunJournal:
    """``checkpoint/frames.jsonl``: one JSON line per frame run, appended as the run goes (``n``: its position in the
    stream; ``detections``: its COCO results; ``image`` and ``annotations``: its entries of the COCO file; ``truth``:
    its detections and ground truth for the scores at the end, or null). A checkpoint records how many of its bytes
    it covers: what lies beyond was written after the save, and a resumed run cuts it off and writes it again."""

    def __init__(self, path: str, keep: Optional[int] = None):
        self.path = path
        os.makedirs(os.path.dirname(path), exist_ok=True)
        if keep is None:
            self._file = open(path, "wb")
            return
        size = os.path.getsize(path) if os.path.isfile(path) else -1
        if size < keep:
            raise ValueError(f"{path}: {max(size, 0)} bytes, but the checkpoint covers {keep}: not the journal of the "
                             "checkpoint's run")
        self._file = open(path, "r+b")
        self._file.truncate(keep)
        self._file.seek(keep)

    @staticmethod
    def records(path: str, nbytes: int) -> Iterator[Dict]:
        """The journal's records in the first ``nbytes`` bytes, read one line at a time (the journal is never held
        whole)."""
        done = 0
        with open(path, "rb") as f:
            for line in f:
                if done + len(line) > nbytes:
                    break
                done += len(line)
                if line.strip():
                    yield json.loads(line)
        if done < nbytes:
            raise ValueError(f"{path}: {done} bytes of whole lines, but the checkpoint covers {nbytes}")

    def add(self, record: Dict) -> None:
        self._file.write(json.dumps(record).encode() + b"\n")

    def sync(self) -> int:
        """Everything added on disk; returns the journal's length in bytes."""
        self._file.flush()
        os.fsync(self._file.fileno())
        return self._file.tell()

    def close(self) -> None:
        self._file.close()


def truth_record(boxes, scores, classes, gt_boxes, gt_classes) -> Dict:
    return {"boxes": boxes.tolist(), "scores": scores.tolist(), "classes": classes.tolist(),
            "gt_boxes": np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4).tolist(),
            "gt_classes": np.asarray(gt_classes, dtype=np.int64).reshape(-1).tolist()}


def truth_frame(record: Dict) -> Dict:
    """A recall frame from its journal record (JSON floats read back exactly)."""
    return {"boxes": np.array(record["boxes"], dtype=np.float64).reshape(-1, 4),
            "scores": np.array(record["scores"], dtype=np.float64).reshape(-1),
            "classes": np.array(record["classes"], dtype=np.int64).reshape(-1),
            "gt_boxes": np.array(record["gt_boxes"], dtype=np.float64).reshape(-1, 4),
            "gt_classes": np.array(record["gt_classes"], dtype=np.int64).reshape(-1)}


def weights_record(cfg, seed: int) -> Dict:
    """What the detector of a run is: ``MODEL.WEIGHTS`` (its absolute path and the SHA-256 of its bytes; a URL as
    given, undigested) and the seed its parameters were initialised from (all of them, with no weights)."""
    path = cfg.MODEL.WEIGHTS
    record = {"path": path, "sha256": None, "seed": int(seed)}
    if path and "://" not in path:
        record["path"] = os.path.abspath(path)
        with open(path, "rb") as f:
            record["sha256"] = hashlib.file_digest(f, "sha256").hexdigest()
    return record


def _describe_weights(record: Dict) -> str:
    if not record["path"]:
        return f"no weights (MODEL.WEIGHTS '', initialised from seed {record['seed']})"
    digest = f", sha256 {record['sha256'][:12]}" if record["sha256"] else ""
    return f"MODEL.WEIGHTS {record['path']}{digest}"


def weights_problem(saved: Dict, current: Dict) -> Optional[str]:
    """Why a run checkpointed with the detector ``saved`` (:func:`weights_record`) cannot go on with ``current``, or
    None: the same bytes (wherever the file now is), or with no weights the same seed."""
    if bool(saved["path"]) != bool(current["path"]):
        same = False
    elif not saved["path"]:
        same = saved["seed"] == current["seed"]
    elif saved["sha256"] or current["sha256"]:
        same = saved["sha256"] == current["sha256"]
    else:
        same = saved["path"] == current["path"]
    if same:
        return None
    return (f"the run was checkpointed with {_describe_weights(saved)}, and this one has {_describe_weights(current)}: "
            "its memory would go on with another detector; resume with the run's weights, or start a new run")


def write_checkpoint(output: str, data: Dict) -> None:
    """Write the checkpoint ``data`` of the run writing ``output``, atomically, with its format and version."""
    data = dict(data, format=_CHECKPOINT_FORMAT, version=_CHECKPOINT_VERSION)
    atomic_write(os.path.join(checkpoint_folder(output), CHECKPOINT_FILE), lambda f: torch.save(data, f))
