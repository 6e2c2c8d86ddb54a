"""A soak of ``run_stream`` itself (``tools/benchmark_memory.py --soak-stream N``): the whole run a robot's long
recording gets, its journal, autosaves and outputs included, over N frames of the soak's lap
(:func:`embodied_bench.soak.lap_frames`, 160 x 120, looped) with a map cap low enough to evict all along.

Reported: the process's resident memory after the warm-up (the first tenth) and at the end, the memory state's own
bytes at both and the growth beyond them, the largest number of cells the map held (never above the cap) and the
cells it evicted, the median per-frame time of the first and last tenths (the drift: a step's whole time, the
journal's line included), each autosave's seconds and the checkpoint's bytes (first, last, largest), the journal's
bytes at the end, and the seconds the outputs took to assemble from it.
"""
import gc
import os
import statistics
import tempfile
import time
from typing import Dict, List, Sequence

import torch

from detic_memory import EmbodiedPredictor
from detic_memory.config import load_config
from detic_memory.data.streams import RecordedStream, StreamFrame
from detic_memory.paths import resolve_project_path
from detic_memory.runtime.run_checkpoint import CHECKPOINT_FILE, checkpoint_folder
from detic_memory.runtime.stream_runner import StreamRun

from .soak import SOAK_CONFIG, H, W, drift_figures, lap_frames, resident_bytes

__all__ = ["STREAM_SOAK_DESCRIPTION", "looped_stream", "run_stream_soak"]

STREAM_SOAK_DESCRIPTION = (
    "A soak of run_stream itself (embodied_bench/stream_soak.py): the synthetic R18 detector at 160x120 (random "
    "weights, every detection written) over the soak's 200-frame lap looped, with autosaves and MODEL.MEMORY.MAX_CELLS "
    "low enough that the map evicts all along; the journal, the checkpoints and the outputs assembled at the end are "
    "the run's. Goals: resident memory growth after the warm-up under 50 MB beyond the memory's own, per-frame drift "
    "under 10 %, autosave time not growing with the run.")


def looped_stream(frames: int, period: int = 200) -> RecordedStream:
    """``frames`` frames of the soak's lap, looped, as a recording: each frame loads its lap position's arrays."""
    lap = lap_frames(period)

    def loader(k):
        return lambda: (lap[k][0], lap[k][1])

    items = [StreamFrame(name=f"lap/{n:07d}", scene_id="patrol", episode_id=0, frame_index=n,
                         intrinsics=lap[n % period][2], pose=lap[n % period][3], loader=loader(n % period))
             for n in range(frames)]
    return RecordedStream("soak", f"soak lap of {period} frames, looped", items, [])


def run_stream_soak(frames: int, autosave_every: int = 1000, max_cells: int = 2000, period: int = 200,
                    device: str = "cpu", opts: Sequence[str] = (), output: str = "", say=print) -> Dict:
    """The soak (see the module's documentation) over ``frames`` frames; returns its figures. ``output``: the run's
    folder (default: a temporary one, removed after)."""
    if frames < max(100, 2 * period):
        raise ValueError(f"--soak-stream {frames}: at least 100 frames and two laps")
    cfg = load_config(resolve_project_path(SOAK_CONFIG),
                      ["MODEL.WEIGHTS", "", "MODEL.DEVICE", device, "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                       "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MEMORY.MAX_CELLS", str(max_cells),
                       "MODEL.MEMORY.ON_FULL", "evict", *opts])
    predictor = EmbodiedPredictor(cfg)
    stream = looped_stream(frames, period)
    tenth = frames // 10
    seconds: List[float] = []
    marks: Dict[int, Dict] = {}
    saves: List[Dict] = []
    most_cells = [0]
    step, save = StreamRun.step, StreamRun.save

    def timed_step(run, n, frame):
        t0 = time.perf_counter()
        result = step(run, n, frame)
        seconds.append(time.perf_counter() - t0)
        state = predictor.memory_store.get("patrol")
        most_cells[0] = max(most_cells[0], state.num_cells)
        if n + 1 in (tenth, frames):
            gc.collect()
            marks[n + 1] = {"resident_bytes": resident_bytes(), "memory_bytes": state.nbytes(),
                            "cells": state.num_cells, "cells_evicted": state.cells_evicted}
            say(f"[soak-stream] frame {n + 1}/{frames}: resident {marks[n + 1]['resident_bytes'] / 2 ** 20:.1f} MiB, "
                f"{state.num_cells} cells ({state.cells_evicted} evicted), {sum(seconds):.0f} s")
        return result

    def timed_save(run, position):
        t0 = time.perf_counter()
        save(run, position)
        saves.append({"position": position, "seconds": round(time.perf_counter() - t0, 4),
                      "checkpoint_bytes": os.path.getsize(os.path.join(checkpoint_folder(run.output), CHECKPOINT_FILE)),
                      "journal_bytes": os.path.getsize(run.journal.path)})

    with tempfile.TemporaryDirectory() as scratch:
        out = output or os.path.join(scratch, "run")
        StreamRun.step, StreamRun.save = timed_step, timed_save
        start = time.perf_counter()
        try:
            run = StreamRun(predictor, stream, out, video=False, overlays=False, progress=False,
                            autosave_every=autosave_every)
            summary = run.run()
        finally:
            StreamRun.step, StreamRun.save = step, save
        total = time.perf_counter() - start
        outputs = {name: os.path.getsize(os.path.join(out, name)) for name in ("detections.json",
                                                                                "detections_coco.json")}
    warm, end = marks[tenth], marks[frames]
    save_seconds = [s["seconds"] for s in saves]
    out_figures = {
        "frames": frames, "period": period, "device": device, "image": f"{W}x{H}", "threads": torch.get_num_threads(),
        "max_cells": max_cells, "autosave_every": autosave_every, "after_warmup": warm, "end": end,
        "most_cells": most_cells[0], **drift_figures(seconds, warm, end),
        "autosaves": len(saves), "autosave_first": saves[0] if saves else None,
        "autosave_last": saves[-1] if saves else None,
        "autosave_seconds_median_first_tenth": round(statistics.median(save_seconds[:max(1, len(saves) // 10)]), 4)
        if saves else None,
        "autosave_seconds_median_last_tenth": round(statistics.median(save_seconds[-max(1, len(saves) // 10):]), 4)
        if saves else None,
        "checkpoint_bytes_largest": max((s["checkpoint_bytes"] for s in saves), default=None),
        "journal_bytes_end": saves[-1]["journal_bytes"] if saves else None,
        "outputs_bytes": outputs, "detections": summary["detections"],
        "assemble_seconds": round(total - sum(seconds) - sum(save_seconds), 1), "seconds": round(total, 1),
        "saves_seconds": save_seconds}
    return out_figures
