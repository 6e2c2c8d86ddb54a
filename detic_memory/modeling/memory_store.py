"""``MemoryStore``: the memory states of a model's streams (scenes), keyed by ``stream_id``.

A stream's state is created on first use. With ``persist="scene"`` it lives until reset; with
``persist="episode"`` a frame of a new ``episode_id`` starts the stream from an empty memory.

A precomputed store may also hold, per stream and episode, what that episode wrote (``episode_parts``, from
:func:`~detic_memory.engine.precompute_memory` with ``MODEL.MEMORY.PRECOMPUTED_EXCLUDE 'episode'``):
:meth:`MemoryStore.state_without_episode` is then the scene's memory as written by its other episodes.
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
        self.episode_parts: Dict[Hashable, Dict[Hashable, object]] = {}  # stream -> episode -> what it wrote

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
            self._states[stream_id] = state
        part = parts[episode_id]
        if part.device != state.device:
            part = parts[episode_id] = part.to(state.device)
        return state.subtract(part)

    def reset(self, stream_id=None):
        """Forget one stream's memory, or every stream's (``stream_id=None``)."""
        if stream_id is None:
            self._states.clear()
            self._episodes.clear()
            self.episode_parts.clear()
        else:
            self._states.pop(stream_id, None)
            self._episodes.pop(stream_id, None)
            self.episode_parts.pop(stream_id, None)

    def set(self, stream_id, state, episode_id=None):
        """Use ``state`` (e.g. a precomputed one) for ``stream_id``."""
        self._states[stream_id] = state
        self._episodes[stream_id] = episode_id

    def decay(self, factor: float, stream_ids: Optional[Iterable] = None):
        """Forget a fraction of every stream's memory (or of ``stream_ids``'), keeping each cell's mean: see
        :meth:`~detic_memory.memory.base.SpatialMemory.decay`. For the next visit of a place."""
        for sid in (self.stream_ids if stream_ids is None else list(stream_ids)):
            self.memory.decay(self.get(sid), factor)
            for part in self.episode_parts.get(sid, {}).values():
                self.memory.decay(part, factor)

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
        parts = {sid: {e: part.state_dict() for e, part in self.episode_parts[sid].items()}
                 for sid in ids if sid in self.episode_parts}
        if parts:
            data["episode_parts"] = parts  # optional: files without it load as before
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
            state = self.memory.init_state(device=device, dtype=self.dtype)
            try:
                state.load_state_dict(entry["state"])
            except (KeyError, ValueError, RuntimeError, TypeError) as e:
                raise ValueError(f"{source}: stream {sid!r}: {e}") from e
            loaded[sid] = (state, entry.get("episode_id"))
        parts_in = data.get("episode_parts", {})
        if not isinstance(parts_in, dict):
            raise ValueError(f"{source}: 'episode_parts' must be a dict of stream_id -> episode_id -> state")
        parts = {}
        for sid, episodes in parts_in.items():
            if sid not in loaded or not isinstance(episodes, dict):
                raise ValueError(f"{source}: episode_parts of stream {sid!r}, which the file has no state for")
            parts[sid] = {}
            for e, sd in episodes.items():
                part = self.memory.init_state(device=device, dtype=self.dtype)
                try:
                    part.load_state_dict(sd)
                except (KeyError, ValueError, RuntimeError, TypeError) as err:
                    raise ValueError(f"{source}: stream {sid!r} episode {e!r}: {err}") from err
                parts[sid][e] = part
        for sid, (state, episode) in loaded.items():  # all or nothing
            self.set(sid, state, episode)
            self.episode_parts.pop(sid, None)
        self.episode_parts.update(parts)
        return list(loaded)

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
