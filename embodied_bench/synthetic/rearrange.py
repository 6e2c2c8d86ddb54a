"""Objects moved between visits: a synthetic scene with some of its furniture swapped, for the memory-across-visits
experiment (``tools/visits_experiment.py``; the paper's robot found some objects moved between its traversals).

:func:`swap_objects` exchanges the places of pairs of labelled objects of different classes that stand on the floor
and carry nothing: every primitive of one object moves by the difference of the two objects' footprint centres, the
other's by its opposite (headings kept). Objects are matched by their instance ids, which stay the same, so the
ground truth of a rendered frame follows each object to its new place.
"""
import dataclasses
from typing import List, Tuple

import numpy as np

from .scene import Scene

__all__ = ["movable_instances", "swap_objects"]

FLOOR_TOLERANCE = 0.05  # metres: an object whose lowest part is this close to the floor stands on it
# what people move in a home or an office (not beds, built-in fireplaces, sinks, toilets, bathtubs)
MOVABLE_CLASSES = ("chair", "sofa", "table", "chest_of_drawers", "cabinet", "tv_monitor")


def _instance_boxes(scene: Scene) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(instance ids, lower corners (I, 3), upper corners (I, 3)) of every labelled instance's primitives' AABBs
    (the half extents taken along the world axes, whatever the yaw: a bound)."""
    ids = np.unique(scene.prim_instance[scene.prim_instance > 0])
    c, s = np.abs(np.cos(scene.prim_yaw)), np.abs(np.sin(scene.prim_yaw))
    hx = c * scene.prim_half[:, 0] + s * scene.prim_half[:, 1]
    hy = s * scene.prim_half[:, 0] + c * scene.prim_half[:, 1]
    half = np.stack([hx, hy, scene.prim_half[:, 2]], axis=1)
    lo_p, hi_p = scene.prim_center - half, scene.prim_center + half
    lo = np.full((len(ids), 3), np.inf)
    hi = np.full((len(ids), 3), -np.inf)
    row = np.searchsorted(ids, scene.prim_instance)
    labelled = scene.prim_instance > 0
    np.minimum.at(lo, row[labelled], lo_p[labelled])
    np.maximum.at(hi, row[labelled], hi_p[labelled])
    return ids, lo, hi


def movable_instances(scene: Scene, classes=MOVABLE_CLASSES) -> List[int]:
    """Instances of ``classes`` standing on the floor with no other object's primitive resting on or above them."""
    from detic_memory.data.classes import PAPER_15_CLASSES

    wanted = np.array([PAPER_15_CLASSES.index(c) + 1 for c in classes])
    ids, lo, hi = _instance_boxes(scene)
    on_floor = lo[:, 2] < FLOOR_TOLERANCE
    # a primitive of another instance (or unlabelled clutter) whose centre is over the footprint and above the top
    centre = scene.prim_center
    over = ((centre[None, :, 0] > lo[:, None, 0]) & (centre[None, :, 0] < hi[:, None, 0]) &
            (centre[None, :, 1] > lo[:, None, 1]) & (centre[None, :, 1] < hi[:, None, 1]) &
            (centre[None, :, 2] >= hi[:, None, 2] - 0.02) & (scene.prim_instance[None, :] != ids[:, None]))
    carries = over.any(axis=1)
    return [int(i) for i in ids[on_floor & ~carries & np.isin(scene.instance_category[ids], wanted)]]


def swap_objects(scene: Scene, pairs: int, rng: np.random.Generator) -> Tuple[Scene, List[Tuple[int, int]]]:
    """A copy of ``scene`` with ``pairs`` pairs of movable objects of different classes swapped; and the pairs."""
    movable = list(movable_instances(scene))
    rng.shuffle(movable)
    ids, lo, hi = _instance_boxes(scene)
    centre_of = {int(i): (l[:2] + h[:2]) / 2 for i, l, h in zip(ids, lo, hi)}
    category = scene.instance_category
    chosen: List[Tuple[int, int]] = []
    free = movable
    while len(chosen) < pairs and free:
        a = free.pop(0)
        partner = next((b for b in free if category[b] != category[a]), None)
        if partner is None:
            continue
        free.remove(partner)
        chosen.append((a, partner))
    if len(chosen) < pairs:
        raise ValueError(f"the scene has {len(chosen)} pairs of movable objects of different classes, not {pairs}")
    centres = scene.prim_center.copy()
    for a, b in chosen:
        shift = np.append(centre_of[b] - centre_of[a], 0.0)
        centres[scene.prim_instance == a] += shift
        centres[scene.prim_instance == b] -= shift
    return dataclasses.replace(scene, prim_center=centres), chosen
