"""Episodes on disk as zarr (docs/architecture.md, "Data").

One group per episode (``episode_000000``, ...), one sub-group per stream, arrays at the stream's native rate
with a ``t`` array of time stamps. Rows are buffered and appended in blocks; an episode is marked
``complete`` only when it is closed, and readers skip incomplete ones, so a crash loses at most the episode in
progress. Attributes are JSON (no pickle anywhere). An episode whose metadata cannot be read (a truncated or
garbled ``zarr.json`` of the episode or of one of its arrays, a ``complete`` flag that is not a boolean) is
skipped with a warning naming it (``EpisodeStore.skipped``): one bad episode never takes the store down.

The stream names and fields that the recorder writes and the datasets read are listed in ``STREAMS``.
"""

from __future__ import annotations

import logging
import math
import queue
import re
import shutil
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr

__all__ = ["STREAMS", "CorruptEpisodeError", "Episode", "EpisodeStore", "EpisodeWriter", "to_json"]

log = logging.getLogger(__name__)

FORMAT = "dpaftg-episodes"
FORMAT_VERSION = 1
_EPISODE_RE = re.compile(r"^episode_(\d{6})$")

# The standard streams (others may be added; every stream has "t").
STREAMS: dict[str, str] = {
    "control": "control rate: action, command, gripper_cmd, q, qd, wrench, phase, skill",
    "wrench/<sensor>": "sensor's native rate: force (3,), torque (3,)",
    "camera/<name>": "planner rate: color (H, W, 3) uint8",
    "gripper/<name>": "control rate (dpaftg record: the gripper's rate): width, force, grasped",
    "joints/<robot>": "the robot's native rate (dpaftg record): q, qd, tau, device_t",
    "plan": "planner rate: payload (flat float vector), skill, visible_t",
    "timing": "control rate: tick cost breakdown (s)",
}


def to_json(value: Any) -> Any:
    """Make ``value`` JSON-serialisable: numpy scalars and arrays to Python, NaN to None, enums to values."""
    if isinstance(value, Mapping):
        return {str(k): to_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_json(value.tolist())
    if isinstance(value, np.generic):
        return to_json(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "value") and hasattr(value, "name") and not isinstance(value, str | int | float):
        return value.value  # enum
    return value


class _StreamBuffer:
    """Rows of one stream waiting to be appended to its arrays."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.rows: dict[str, list[Any]] = {}
        self.shapes: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
        self.n = 0

    def add(self, t: float, fields: Mapping[str, Any]) -> None:
        row = {"t": np.float64(t), **fields}
        if self.shapes and set(row) != set(self.shapes):
            raise ValueError(f"stream '{self.name}': fields {sorted(row)} differ from the first row's "
                             f"{sorted(self.shapes)}")
        for key, value in row.items():
            arr = np.asarray(value)
            if arr.dtype.kind == "f" and arr.dtype != np.float32:  # float32 stays (images, features)
                arr = arr.astype(np.float64, copy=False)
            elif arr.dtype.kind == "b":
                arr = arr.astype(np.bool_, copy=False)
            expected = self.shapes.get(key)
            if expected is None:
                self.shapes[key] = (arr.shape, arr.dtype)
            elif arr.shape != expected[0]:
                raise ValueError(f"stream '{self.name}', field '{key}': shape {arr.shape} differs from the first "
                                 f"row's {expected[0]}")
            self.rows.setdefault(key, []).append(np.array(arr, dtype=expected[1] if expected else arr.dtype))
        self.n += 1

    def take(self) -> dict[str, np.ndarray]:
        out = {k: np.stack(v) for k, v in self.rows.items()}
        self.rows = {}
        self.n = 0
        return out


class EpisodeWriter:
    """Appends rows to one episode. ``background=True`` moves the zarr writes to a worker thread.

    Not thread-safe for concurrent ``append`` calls: one writer per producer (the control loop).
    """

    def __init__(self, group: zarr.Group, flush_rows: int = 600, background: bool = False) -> None:
        self.group = group
        self.name = group.path.rsplit("/", 1)[-1]
        self._buffers: dict[str, _StreamBuffer] = {}
        self._flush_rows = flush_rows
        self._events: list[dict[str, Any]] = []
        self._closed = False
        self._queue: queue.Queue[tuple[str, dict[str, np.ndarray]] | None] | None = None
        self._worker: threading.Thread | None = None
        self._error: BaseException | None = None
        if background:
            self._queue = queue.Queue(maxsize=256)
            self._worker = threading.Thread(target=self._work, name=f"zarr-{self.name}", daemon=True)
            self._worker.start()

    # -- producer side ----------------------------------------------------------------------------
    def append(self, stream: str, t: float, **fields: Any) -> None:
        if self._closed:
            raise RuntimeError(f"episode {self.name} is closed")
        buf = self._buffers.get(stream)
        if buf is None:
            buf = self._buffers[stream] = _StreamBuffer(stream)
        buf.add(t, fields)
        if buf.n >= self._flush_rows:
            self._submit(stream, buf.take())

    def add_event(self, event: Mapping[str, Any]) -> None:
        self._events.append(to_json(dict(event)))

    def set_attrs(self, **attrs: Any) -> None:
        self.group.attrs.update(to_json(attrs))

    def flush(self, wait: bool = True) -> None:
        """Hand every buffered row to storage; ``wait=False`` (background mode) returns without waiting for
        the worker (a recorder flushing on a timer, so that a kill loses only the rows since)."""
        for stream, buf in self._buffers.items():
            if buf.n:
                self._submit(stream, buf.take())
        if self._queue is not None and wait:
            self._queue.join()
        self._raise_worker_error()

    def close(self, complete: bool = True, **attrs: Any) -> None:
        """Flush everything; mark the episode complete (or not, e.g. after a fault) and stop the worker."""
        if self._closed:
            return
        self.flush()
        if self._queue is not None and self._worker is not None:
            self._queue.put(None)
            self._worker.join()
        self._closed = True
        self.group.attrs.update(to_json({**attrs, "events": self._events, "complete": bool(complete)}))

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(complete=exc_type is None)

    # -- storage side -----------------------------------------------------------------------------
    def _submit(self, stream: str, block: dict[str, np.ndarray]) -> None:
        self._raise_worker_error()
        if self._queue is None:
            self._write(stream, block)
        else:
            self._queue.put((stream, block))

    def _work(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                if self._error is None:
                    self._write(*item)
            except BaseException as exc:  # reported to the producer at its next call
                self._error = exc
            finally:
                self._queue.task_done()

    def _raise_worker_error(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"episode {self.name}: writing failed") from self._error

    def _write(self, stream: str, block: dict[str, np.ndarray]) -> None:
        grp = self.group.require_group(stream)
        for key, data in block.items():
            if key in grp:
                arr = grp[key]
                arr.append(data, axis=0)
            else:
                row_bytes = max(1, int(np.prod(data.shape[1:], dtype=np.int64)) * data.dtype.itemsize)
                chunk_rows = max(1, min(4096, (1 << 20) // row_bytes))
                arr = grp.create_array(key, shape=data.shape, chunks=(chunk_rows, *data.shape[1:]),
                                       dtype=data.dtype)
                arr[...] = data


class Episode:
    """A read-only view of a stored episode. ``ep["control"]`` loads that stream's arrays."""

    def __init__(self, group: zarr.Group) -> None:
        self.group = group
        self.name = group.path.rsplit("/", 1)[-1]
        self.attrs: dict[str, Any] = dict(group.attrs)

    @property
    def streams(self) -> list[str]:
        out: list[str] = []

        def walk(g: zarr.Group, prefix: str) -> None:
            for name, child in sorted(g.members()):
                if isinstance(child, zarr.Group):
                    path = f"{prefix}{name}"
                    if "t" in child:
                        out.append(path)
                    walk(child, f"{path}/")

        walk(self.group, "")
        return out

    def __contains__(self, stream: str) -> bool:
        return stream in self.streams

    def __getitem__(self, stream: str) -> dict[str, np.ndarray]:
        try:
            grp = self.group[stream]
        except KeyError:
            raise KeyError(f"episode {self.name} has no stream '{stream}'; streams: {self.streams}") from None
        return {name: arr[...] for name, arr in grp.arrays()}

    def field(self, stream: str, name: str) -> np.ndarray:
        return self.group[stream][name][...]

    def __repr__(self) -> str:
        return f"Episode({self.name}, streams={self.streams})"


class CorruptEpisodeError(ValueError):
    """An episode whose metadata cannot be read; the text names the episode, the store and the fault."""


class EpisodeStore:
    """A directory of episodes. ``mode``: "r" read-only, "a" read/append (created if missing), "w" overwrite."""

    def __init__(self, path: str | Path, mode: str = "a") -> None:
        if mode not in ("r", "a", "w"):
            raise ValueError(f"EpisodeStore: mode must be 'r', 'a' or 'w', got '{mode}'")
        self.path = Path(path)
        if mode == "r" and not self.path.exists():
            raise FileNotFoundError(f"no episode store at {self.path}")
        self.root = zarr.open_group(str(self.path), mode=mode)
        if mode != "r":
            if self.root.attrs.get("format") not in (None, FORMAT):
                raise ValueError(f"{self.path} is not a dpaftg episode store")
            self.root.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION})
        elif self.root.attrs.get("format") != FORMAT:
            raise ValueError(f"{self.path} is not a dpaftg episode store (attrs: {dict(self.root.attrs)})")
        self._lock = threading.Lock()
        self._sound: set[str] = set()  # complete episodes whose metadata was read whole (they never change)
        self.skipped: dict[str, str] = {}  # episode -> why it could not be read (warned about once)

    def _names(self) -> list[str]:
        """Episode groups, from the directory: zarr's own listing parses every member's metadata and fails
        whole on one corrupt file. (Counted here, a corrupt episode's number is never reused either.)"""
        if not self.path.is_dir():
            return []
        return sorted(p.name for p in self.path.iterdir() if _EPISODE_RE.match(p.name) and p.is_dir())

    def _check(self, name: str) -> tuple[zarr.Group | None, bool]:
        """(group, complete), or (None, False) with a warning when its metadata cannot be read."""
        try:
            group = self.root[name]
            if not isinstance(group, zarr.Group):
                raise TypeError("not a zarr group")
            complete = group.attrs.get("complete", False)
            if not isinstance(complete, bool):
                raise TypeError(f"its 'complete' flag is {complete!r}, not true or false")
            if complete and name not in self._sound:
                for _ in group.members(max_depth=None):  # every stream's and array's metadata parses
                    pass
                self._sound.add(name)
        except Exception as exc:  # whatever zarr or json raise for a file on disk
            why = f"{type(exc).__name__}: {exc}"
            if self.skipped.get(name) != why:
                log.warning("episode store %s: episode %s skipped, its metadata cannot be read (%s)",
                            self.path, name, why)
            self.skipped[name] = why
            return None, False
        self.skipped.pop(name, None)
        return group, complete

    def _next_name(self) -> str:
        """The next episode's group name, one past the highest on disk (call with the lock held)."""
        names = self._names()
        index = int(_EPISODE_RE.match(names[-1]).group(1)) + 1 if names else 0  # type: ignore[union-attr]
        return f"episode_{index:06d}"

    def create_episode(self, attrs: Mapping[str, Any] | None = None, *, flush_rows: int = 600,
                       background: bool = False) -> EpisodeWriter:
        with self._lock:
            group = self.root.create_group(self._next_name())
        group.attrs.update(to_json({**(attrs or {}), "complete": False}))
        return EpisodeWriter(group, flush_rows=flush_rows, background=background)

    def copy_episode(self, source: EpisodeStore, name: str, *, provenance: bool = True) -> str:
        """Copy the complete episode ``name`` of ``source`` into this store under the next free number, its
        files as they are (no re-encoding), with ``copied_from`` (the source store and episode) in its attrs
        unless ``provenance`` is False (a parallel collection's scratch parts). Returns the new episode's name."""
        if source.path.resolve() == self.path.resolve():
            raise ValueError(f"copy_episode: {self.path} is both the source and the destination")
        group, complete = source._check(name)
        if group is None or not complete:
            raise ValueError(f"episode {name} in {source.path} is not complete: not copied")
        with self._lock:
            new = self._next_name()
            shutil.copytree(source.path / name, self.path / new)
        if provenance:
            copied = zarr.open_group(str(self.path / new), mode="a")
            copied.attrs["copied_from"] = {"store": str(source.path), "episode": name}
        return new

    def episodes(self, include_incomplete: bool = False) -> list[str]:
        """Names of the complete episodes (with ``include_incomplete``: of every readable one); episodes whose
        metadata cannot be read are left out and named in ``skipped``."""
        out = []
        for name in self._names():
            group, complete = self._check(name)
            if group is not None and (complete or include_incomplete):
                out.append(name)
        return out

    def read(self, name: str) -> Episode:
        if name not in self._names():
            raise KeyError(f"no episode '{name}' in {self.path}")
        group, _ = self._check(name)
        if group is None:
            raise CorruptEpisodeError(f"episode {name} in {self.path}: metadata cannot be read "
                                      f"({self.skipped[name]})")
        return Episode(group)

    def __iter__(self) -> Iterator[Episode]:
        for name in self.episodes():
            yield self.read(name)

    def __len__(self) -> int:
        return len(self.episodes())

    def summary(self) -> dict[str, Any]:
        eps = [self.read(n) for n in self.episodes()]
        return {"path": str(self.path), "episodes": len(eps),
                "incomplete": len(self.episodes(include_incomplete=True)) - len(eps),
                "shapes": sorted({str(e.attrs.get("shape")) for e in eps}), "skipped": dict(self.skipped)}

    def __repr__(self) -> str:
        return f"EpisodeStore({self.path}, {len(self)} episodes)"

