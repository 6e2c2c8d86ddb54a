"""The memory side of the research switches: the occupancy-gated implicit object memory (``MIN_OCCUPANCY``) and a
store that keeps what each episode of a precomputed walk wrote (``PRECOMPUTED_EXCLUDE 'episode'``)."""
from typing import Dict, Hashable

import torch
from torch import Tensor

from detic_memory.memory import ImplicitObjectMemory, MemoryState
from detic_memory.modeling import MemoryStore

__all__ = ["OccupancyGatedObjectMemory", "EpisodePartsStore", "EpisodePartsRecorder"]


class OccupancyGatedObjectMemory(ImplicitObjectMemory):
    """The implicit object memory with an occupancy gate on its read: each cell also counts ``W``, the views in which
    an object was written there, and reads zeros unless ``W / V >= min_occupancy``. A detection that fires in few of
    the views of the place it marks (a false positive of one viewpoint) is then not read back, however confident; an
    object detected in most views is read as without the gate (``M / V``). The explicit memory's tau_o (Eq. 11) is
    this fraction, measured there on normalised features. ``W`` is scaled with ``M`` by decay, so ``W / V`` is kept.
    """

    aux_fields = {"object_views": torch.float32}
    scaled_aux_fields = ("object_views",)

    def __init__(self, min_occupancy: float, **kwargs):
        super().__init__(**kwargs)
        self.min_occupancy = float(min_occupancy)
        if not 0.0 <= self.min_occupancy <= 1.0:
            raise ValueError(f"min_occupancy must be in [0, 1], got {min_occupancy!r}")

    def extra_repr(self) -> str:
        return super().extra_repr() + f", min_occupancy={self.min_occupancy}"

    def _after_write(self, st: MemoryState, frows: Tensor) -> None:
        st.aux["object_views"][frows] += 1.0  # W += 1 where an object was written in this view

    def _readable(self, st: MemoryState, feature_rows: Tensor, has: Tensor, views: Tensor) -> Tensor:
        # W / V >= min_occupancy, with a relative tolerance for W / V's rounding
        w = st.aux["object_views"][feature_rows.clamp(min=0)].to(views.dtype)
        return has & (w >= (self.min_occupancy - 1e-6) * views)


class EpisodePartsStore(MemoryStore):
    """A :class:`MemoryStore` that may also hold, per stream and episode, what that episode wrote (``episode_parts``,
    recorded by :class:`EpisodePartsRecorder` while the memory is precomputed): :meth:`state_without_episode` is then
    the scene's memory as written by its other episodes. The parts are saved in the memory file beside the states
    (``episode_parts``; the plugin's own store ignores them)."""

    def __init__(self, memory, persist: str = "scene", dtype: torch.dtype = torch.float32):
        super().__init__(memory, persist=persist, dtype=dtype)
        self.episode_parts: Dict[Hashable, Dict[Hashable, MemoryState]] = {}  # stream -> episode -> what it wrote

    def state_without_episode(self, stream_id, episode_id, device=None):
        """A new state: ``stream_id``'s memory without what its episode ``episode_id`` wrote (KeyError naming the
        stream or episode when the store has no such part)."""
        parts = self.episode_parts.get(stream_id)
        if parts is None:
            raise KeyError(f"no episode parts for stream_id={stream_id!r}: the precomputed memory was made without "
                           "MODEL.MEMORY.PRECOMPUTED_EXCLUDE 'episode' (precompute it again with it set)")
        if episode_id not in parts:
            raise KeyError(f"stream_id={stream_id!r} has no episode {episode_id!r} in its precomputed memory "
                           f"(episodes: {sorted(parts, key=str)})")
        state = self.get(stream_id)
        if device is not None and state.device != torch.device(device):
            state = state.to(device)
            self.set(stream_id, state, self._episodes.get(stream_id))
        part = parts[episode_id]
        if part.device != state.device:
            part = parts[episode_id] = part.to(state.device)
        return state.subtract(part)

    def reset(self, stream_id=None):
        super().reset(stream_id)
        if stream_id is None:
            self.episode_parts.clear()
        else:
            self.episode_parts.pop(stream_id, None)

    def decay(self, factor: float, stream_ids=None):
        ids = self.stream_ids if stream_ids is None else list(stream_ids)
        super().decay(factor, ids)
        for sid in ids:
            for part in self.episode_parts.get(sid, {}).values():
                self.memory.decay(part, factor)

    def state_dict(self, stream_ids=None):
        data = super().state_dict(stream_ids)
        parts = {sid: {e: part.state_dict() for e, part in self.episode_parts[sid].items()}
                 for sid in data["streams"] if sid in self.episode_parts}
        if parts:
            data["episode_parts"] = parts
        return data

    def load_state_dict(self, data, source: str = "state dict", device=None):
        streams = data.get("streams") if isinstance(data, dict) else None
        parts_in = data.get("episode_parts", {}) if isinstance(data, dict) else {}
        if not isinstance(parts_in, dict):
            raise ValueError(f"{source}: 'episode_parts' must be a dict of stream_id -> episode_id -> state")
        parts = {}
        for sid, episodes in parts_in.items():
            if not isinstance(streams, dict) or sid not in streams or not isinstance(episodes, dict):
                raise ValueError(f"{source}: episode_parts of stream {sid!r}, which the file has no state for")
            parts[sid] = {e: self.load_state(sd, f"{source}: stream {sid!r} episode {e!r}", device)
                          for e, sd in episodes.items()}
        loaded = super().load_state_dict(data, source, device)  # all or nothing: the parts are checked already
        for sid in loaded:
            self.episode_parts.pop(sid, None)
        self.episode_parts.update(parts)
        return loaded


class EpisodePartsRecorder:
    """Records into ``store.episode_parts`` what each (stream, episode) of a walk wrote: at each episode's first frame
    the stream's state is copied; when the next episode (or the walk's end) comes, the part is the state less that
    copy. A ``walk_observer`` of :func:`detic_memory.engine.precompute_memory`."""

    def __init__(self, store: EpisodePartsStore):
        self.store = store
        self.current = {}  # stream -> (episode, copy of the state at the episode's start, or None: empty)

    def _check_no_eviction(self, stream):
        """Subtracting an episode's part is exact only when no cell of the walk was ever dropped: refuse one that
        evicted (naming the keys to change)."""
        state = self.store.get(stream)
        evicted = int(getattr(state, "cells_evicted", 0))
        if evicted:
            raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_EXCLUDE 'episode': the precomputed memory of stream {stream!r} "
                             f"evicted {evicted} cells (MODEL.MEMORY.MAX_CELLS={state.max_cells}, ON_FULL "
                             f"{state.on_full!r}), after which an episode's part cannot be subtracted exactly; raise "
                             "MODEL.MEMORY.MAX_CELLS for the precomputation, or set PRECOMPUTED_EXCLUDE ''")

    def _close(self, stream):
        episode, start = self.current.pop(stream)
        self._check_no_eviction(stream)
        state = self.store.get(stream)
        part = state.clone() if start is None else state.difference(start)
        self.store.episode_parts.setdefault(stream, {})[episode] = part

    def before(self, batch):
        for x in batch:
            stream, episode = x["stream_id"], x.get("episode_id")
            if stream in self.current and self.current[stream][0] == episode and not x.get("memory_reset", False):
                continue
            if stream in self.current:
                self._close(stream)
            if x.get("memory_reset", False) or stream not in self.store:
                self.store.episode_parts.pop(stream, None)
                start = None
            else:
                start = self.store.get(stream).clone()
            self.current[stream] = (episode, start)

    def finish(self):
        for stream in list(self.current):
            self._close(stream)
