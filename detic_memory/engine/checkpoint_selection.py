"""Checkpoint selection by the paper's rule, from a Detectron2 training output folder.

Among the checkpoints evaluated on the validation set, take the best AP50; if an earlier checkpoint is
within ``tolerance`` (0.3) AP50 of the best, prefer the earliest such one.

Pure functions, no detectron2 import. The iteration numbering they rely on (detectron2 0.6, fvcore):

- ``EvalHook`` evaluates in ``after_step`` of iteration ``i`` when ``(i + 1) % TEST.EVAL_PERIOD == 0``
  (except for the last step) and logs the results at ``iteration = i``; the final evaluation runs in
  ``after_train`` and is logged at ``iteration = max_iter`` (the trainer sets ``storage.iter`` to
  ``max_iter`` after a completed run).
- ``PeriodicCheckpointer`` saves ``model_{i:07d}.pth`` in ``after_step`` of iteration ``i`` when
  ``(i + 1) % SOLVER.CHECKPOINT_PERIOD == 0``, and ``model_final.pth`` after iteration ``max_iter - 1``.
  It runs before ``EvalHook``, so the evaluation logged at ``i`` scores the weights in ``model_{i:07d}.pth``
  (when ``CHECKPOINT_PERIOD`` divides ``i + 1``) and the one logged at ``max_iter`` scores ``model_final.pth``.
- ``JSONWriter`` appends one JSON object per line to ``metrics.json``: ``{"iteration": i, <scalar>: value}``.
  Evaluation results are flattened to ``"bbox/AP50"`` with one test dataset and to
  ``"<dataset>/bbox/AP50"`` with several.
"""
import json
import math
import os
from typing import List, NamedTuple, Optional, Sequence, Tuple

__all__ = ["Selection", "read_eval_records", "select_checkpoint", "checkpoint_path"]

#: Slack on the tolerance comparison so that a difference of exactly ``tolerance`` counts as within,
#: despite float rounding (e.g. 41.6 - 41.3 = 0.30000000000000426).
_ROUNDING_SLACK = 1e-9


class Selection(NamedTuple):
    """Result of :func:`select_checkpoint` (a 4-tuple)."""

    iteration: int
    value: float
    best_iteration: int
    best_value: float


def read_eval_records(metrics_json_path: str, metric: str = "bbox/AP50") -> List[Tuple[int, float]]:
    """The ``(iteration, value)`` pairs of ``metric`` logged in a Detectron2 ``metrics.json``, by iteration.

    Lines without ``metric`` (training scalars, other evaluations) are skipped, and so are blank lines.
    When an iteration appears more than once (a resumed run appends to the same file and repeats the
    iterations after its checkpoint), its last value wins: it scores the checkpoint file written last.

    Returns an empty list when no line holds any metric ending with ``"AP50"`` (no evaluation logged yet).

    Raises:
        ValueError: a line is not a JSON object, or the line with ``metric`` lacks an integer
            ``"iteration"`` or a numeric value (the message names the file and the 1-based line number);
            or ``metric`` never appears while other ``...AP50`` metrics do (the message lists them).
    """
    by_iteration = {}
    ap50_keys = set()
    with open(metrics_json_path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            where = f"{metrics_json_path}, line {lineno}"
            try:
                entry = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{where}: not valid JSON ({e})") from None
            if not isinstance(entry, dict):
                raise ValueError(f"{where}: expected a JSON object, got {type(entry).__name__}")
            ap50_keys.update(k for k in entry if k.endswith("AP50"))
            if metric not in entry:
                continue
            iteration, value = entry.get("iteration"), entry[metric]
            if not isinstance(iteration, int) or isinstance(iteration, bool):
                raise ValueError(f"{where}: {metric!r} is logged without an integer 'iteration'")
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ValueError(f"{where}: {metric!r} is not a number: {value!r}")
            by_iteration[iteration] = float(value)
    if not by_iteration and ap50_keys:
        raise ValueError(
            f"metric {metric!r} not found in {metrics_json_path}; metrics ending with 'AP50' there: "
            + ", ".join(sorted(ap50_keys))
        )
    return sorted(by_iteration.items())


def select_checkpoint(records: Sequence[Tuple[int, float]], tolerance: float = 0.3) -> Selection:
    """Apply the selection rule to ``(iteration, value)`` records.

    The best record has the highest value (the earliest of equal highest values). The selected one is
    the earliest record whose value is at least ``best_value - tolerance``: a difference of exactly
    ``tolerance`` counts as within (``<=``). Records with a NaN or infinite value (e.g. AP of an
    evaluation without detections) are ignored.

    Returns:
        ``Selection(iteration, value, best_iteration, best_value)``.

    Raises:
        ValueError: no record with a finite value, or a negative ``tolerance``.
    """
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    finite = sorted((int(it), float(v)) for it, v in records if math.isfinite(v))
    if not finite:
        raise ValueError("no evaluation record with a finite value to select from")
    best_iteration, best_value = max(finite, key=lambda r: (r[1], -r[0]))
    iteration, value = next(r for r in finite if best_value - r[1] <= tolerance + _ROUNDING_SLACK)
    return Selection(iteration, value, best_iteration, best_value)


def checkpoint_path(output_dir: str, iteration: int, max_iter: Optional[int] = None) -> str:
    """The checkpoint file in ``output_dir`` holding the weights evaluated at ``iteration``.

    ``model_final.pth`` when ``max_iter`` is given and ``iteration`` is ``max_iter`` (the final evaluation)
    or ``max_iter - 1`` (the last step); ``model_{iteration:07d}.pth`` otherwise.

    Raises:
        ValueError: ``iteration`` is beyond ``max_iter``.
        FileNotFoundError: the file does not exist (the message names it).
    """
    if max_iter is not None and iteration > max_iter:
        raise ValueError(f"iteration {iteration} is beyond max_iter {max_iter}")
    if max_iter is not None and iteration >= max_iter - 1:
        name = "model_final.pth"
    else:
        name = f"model_{iteration:07d}.pth"
    path = os.path.join(output_dir, name)
    if not os.path.isfile(path):
        hint = (
            "; PeriodicCheckpointer saves model_{i:07d}.pth only when i + 1 is a multiple of "
            "SOLVER.CHECKPOINT_PERIOD, so it should divide TEST.EVAL_PERIOD"
        )
        if max_iter is None:
            hint += "; the final evaluation (logged at iteration max_iter) maps to model_final.pth only with max_iter"
        raise FileNotFoundError(f"checkpoint for iteration {iteration} not found: {path}{hint}")
    return path
