"""``MemoryStore``: the memory states of a model's streams (scenes), keyed by ``stream_id``.

A stream's state is created on first use. With ``persist="scene"`` it lives until reset; with
``persist="episode"`` a frame of a new ``episode_id`` starts the stream from an empty memory.

The store saves to and loads from one file (``torch.save``; written atomically: a temporary file in
the same folder, then renamed, so a failed save never leaves a half-written file behind).
"""
import os
from typing import Dict, Hashable, Iterable, List, Optional, Sequence

import torch

from ..io import atomic_write

__all__ = ["MemoryStore"]

_FORMAT = "detic_memory.MemoryStore"
_VERSION = 1


class MemoryStore:
    def __init__(self, memory, persist: str = "scene", dtype: torch.dtype = torch.float32):
        if persist not in ("scene", "episode"):
            raise ValueError(f"persist={persist!r}: expected 'scene' or 'episode'")
        self.memory = memory
        self.persist = persist
        self.dtype = dtype  # of the states it creates and loads (MODEL.MEMORY.STORAGE_DTYPE)
        self._states: Dict[Hashable, object] = {}
        self._episodes: Dict[Hashable, Optional[Hashable]] = {}

    # ------------------------------------------------------------------ access
    def __contains__(self, stream_id) -> bool:
        return stream_id in self._states

    def __len__(self) -> int:
        return len(self._states)

    @property
    def stream_ids(self) -> List[Hashable]:
        return list(self._states)

    def get(self, stream_id):
        """The state of ``stream_id`` (KeyError if the stream has none)."""
        if stream_id not in self._states:
            raise KeyError(f"no memory for stream_id={stream_id!r}; known streams: {self.stream_ids}")
        return self._states[stream_id]

    def state(self, stream_id, episode_id=None, device=None, dtype=None):
        """The state to use for a frame of ``stream_id`` / ``episode_id``, created when needed (``dtype``: the
        store's by default)."""
        state = self._states.get(stream_id)
        new_episode = self.persist == "episode" and self._episodes.get(stream_id) != episode_id
        if state is None or new_episode:
            state = self.memory.init_state(device=device, dtype=dtype or self.dtype)
            self._states[stream_id] = state
        elif device is not None and state.device != torch.device(device):
            state = state.to(device)
            self._states[stream_id] = state
        self._episodes[stream_id] = episode_id
        return state

    def states_for(self, stream_ids: Sequence, episode_ids: Sequence, device=None, dtype=None):
        """One state per batch element, in batch order (elements of one stream share it)."""
        return [self.state(s, e, device=device, dtype=dtype) for s, e in zip(stream_ids, episode_ids)]

    def reset(self, stream_id=None):
        """Forget one stream's memory, or every stream's (``stream_id=None``)."""
        if stream_id is None:
            self._states.clear()
            self._episodes.clear()
        else:
            self._states.pop(stream_id, None)
            self._episodes.pop(stream_id, None)

    def set(self, stream_id, state, episode_id=None):
        """Use ``state`` (e.g. a precomputed one) for ``stream_id``."""
        self._states[stream_id] = state
        self._episodes[stream_id] = episode_id

    def decay(self, factor: float, stream_ids: Optional[Iterable] = None):
        """Forget a fraction of every stream's memory (or of ``stream_ids``'), keeping each cell's mean: see
        :meth:`~detic_memory.memory.base.SpatialMemory.decay`. For the next visit of a place."""
        for sid in (self.stream_ids if stream_ids is None else list(stream_ids)):
            self.memory.decay(self.get(sid), factor)

    # ------------------------------------------------------------------ files
    def state_dict(self, stream_ids: Optional[Iterable] = None):
        ids = self.stream_ids if stream_ids is None else list(stream_ids)
        data = {
            "format": _FORMAT,
            "version": _VERSION,
            "memory_type": getattr(self.memory, "kind", type(self.memory).__name__),
            "persist": self.persist,
            "streams": {
                sid: {"state": self.get(sid).state_dict(), "episode_id": self._episodes.get(sid)} for sid in ids
            },
        }
        return data

    def load_state_dict(self, data, source: str = "state dict", device=None):
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise ValueError(f"{source}: not a detic_memory memory file (missing format '{_FORMAT}')")
        if data.get("version") != _VERSION:
            raise ValueError(f"{source}: memory file version {data.get('version')!r}, expected {_VERSION}")
        kind = getattr(self.memory, "kind", type(self.memory).__name__)
        if data.get("memory_type") != kind:
            raise ValueError(f"{source}: holds '{data.get('memory_type')}' memory, this model uses '{kind}'")
        streams = data.get("streams")
        if not isinstance(streams, dict):
            raise ValueError(f"{source}: 'streams' must be a dict of stream_id -> state")
        loaded = {}
        for sid, entry in streams.items():
            if not isinstance(entry, dict) or "state" not in entry:
                raise ValueError(f"{source}: stream {sid!r} has no 'state'")
            state = self.load_state(entry["state"], f"{source}: stream {sid!r}", device)
            loaded[sid] = (state, entry.get("episode_id"))
        for sid, (state, episode) in loaded.items():  # all or nothing
            self.set(sid, state, episode)
        return list(loaded)

    def load_state(self, state_dict, source: str, device=None):
        """A new state of the store's memory and dtype loaded from ``state_dict``; a ValueError naming ``source``
        when it does not fit."""
        state = self.memory.init_state(device=device, dtype=self.dtype)
        try:
            state.load_state_dict(state_dict)
        except (KeyError, ValueError, RuntimeError, TypeError) as e:
            raise ValueError(f"{source}: {e}") from e
        return state

    def save(self, path: str, stream_ids: Optional[Iterable] = None):
        """Write the states (all, or ``stream_ids``) to ``path`` atomically."""
        data = self.state_dict(stream_ids)
        atomic_write(path, lambda f: torch.save(data, f))

    def load(self, path: str, device=None):
        """Load states saved by :meth:`save` (streams in the file replace those in the store); returns their ids."""
        if not os.path.isfile(path):
            raise FileNotFoundError(f"memory file not found: {path}")
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # unpickling errors have many types
            raise ValueError(f"{path}: cannot be read as a memory file ({e})") from e
        return self.load_state_dict(data, source=path, device=device)
