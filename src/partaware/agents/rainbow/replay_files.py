"""The replay memory's frame ring on disk, for checkpoints: fixed chunks of slots, each compressed (zlib level 1)
into a file of its own with a CRC-32, and a manifest (a JSON-able dict) that goes into the checkpoint.

A 1M memory is 7 GB of frames, so a checkpoint cannot rewrite it every time (Dopamine gzips every array each
iteration, ``circular_replay_buffer.py:719-760``). Here:

- only the chunks written since the previous manifest are written again: each chunk carries the replay's
  ``chunk_stamps`` value (the add count when it was last written), and a chunk whose stamp matches the
  previous manifest's reuses that manifest's file;
- every write goes to a new file name (chunk number, stamp, CRC), so the files the last good checkpoint
  names are never overwritten: a full disk while saving leaves them, and that checkpoint, intact;
- files are written through :func:`partaware.fileio.write_with` (temporary name, fsync, rename; a failure
  to write is one :class:`~partaware.errors.WriteError` naming the file), and the folder is fsynced before
  the manifest is returned, so the checkpoint that records the manifest is written after its chunks;
- a chunk never written (all zeros) has no file at all;
- :func:`load_frames` checks every chunk (present, its size, its CRC, its decompressed size) and reports a bad
  one as one :class:`~partaware.errors.CheckpointError` line naming the file;
- :func:`unreferenced` lists the chunk files no kept manifest names, which the trainer deletes after its
  checkpoint rotation.

zlib level 1 is in the standard library, needs no new dependency, and Atari frames (large flat areas) compress
well under it: 16,384 slots (116 MB raw) of random play shrank 47x for Breakout and 24x for
Montezuma's Revenge, at ~170 MB/s per core (decompression ~250 MB/s). Chunks are compressed and decompressed in
up to :data:`_MAX_THREADS` threads (zlib lets go of the GIL), so a resume reads a 1M memory in seconds on a
machine with cores to spare.
"""

from __future__ import annotations

import os
import re
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import CheckpointError
from ...fileio import fsync_dir, write_with, writing
from .replay import ReplayMemory

__all__ = ["MANIFEST_FORMAT", "save_frames", "load_frames", "unreferenced", "chunk_file_name"]

MANIFEST_FORMAT = 1
CODEC = "zlib-1"
_LEVEL = 1
#: slots compressed per call, so no chunk-sized compressed copy sits in memory beside the ring
_BLOCK_SLOTS = 1024
#: threads that compress or decompress chunks side by side
_MAX_THREADS = 8
_CHUNK_NAME = re.compile(r"^frames-\d{5}-\d+-[0-9a-f]{8}\.zlib$")


def chunk_file_name(chunk: int, stamp: int, crc: int) -> str:
    """A chunk's file name: its number, the add count of its last write and its CRC, so two different
    contents never share a name."""
    return f"frames-{chunk:05d}-{stamp}-{crc:08x}.zlib"


def _chunk_range(replay: ReplayMemory, chunk: int) -> tuple[int, int]:
    start = chunk * replay.chunk_slots
    return start, min(start + replay.chunk_slots, replay.slots)


def _compress(replay: ReplayMemory, chunk: int) -> tuple[list[bytes], int, int]:
    """The chunk's compressed blocks, their CRC-32 and total size."""
    start, stop = _chunk_range(replay, chunk)
    compressor = zlib.compressobj(_LEVEL)
    blocks: list[bytes] = []
    for block_start in range(start, stop, _BLOCK_SLOTS):
        block = replay.frames[block_start : min(block_start + _BLOCK_SLOTS, stop)]
        blocks.append(compressor.compress(memoryview(np.ascontiguousarray(block)).cast("B")))
    blocks.append(compressor.flush())
    crc = 0
    for block in blocks:
        crc = zlib.crc32(block, crc)
    return blocks, crc, sum(len(b) for b in blocks)


def _layout(replay: ReplayMemory) -> dict[str, Any]:
    return {
        "format": MANIFEST_FORMAT,
        "codec": CODEC,
        "chunk_slots": replay.chunk_slots,
        "slots": replay.slots,
        "frame_shape": list(replay.frame_shape),
        "dtype": "uint8",
    }


def save_frames(replay: ReplayMemory, folder: Path, previous: dict | None = None) -> dict:
    """Write the chunks of ``replay.frames`` that changed since the manifest ``previous`` (all written ones
    when None, or when ``previous`` has another layout) into ``folder`` and return the new manifest."""
    folder = Path(folder)
    with writing(folder):
        folder.mkdir(parents=True, exist_ok=True)
    layout = _layout(replay)
    reusable: dict[int, dict] = {}
    if previous is not None and all(previous.get(k) == v for k, v in layout.items()):
        reusable = {int(entry["chunk"]): entry for entry in previous["chunks"]}
    entries: list[dict] = []
    to_write: list[int] = []
    for chunk, stamp in enumerate(replay.chunk_stamps.tolist()):
        start, stop = _chunk_range(replay, chunk)
        old = reusable.get(chunk)
        if stamp == 0:
            entry = {"chunk": chunk, "file": None, "stamp": 0, "crc32": 0, "bytes": 0}
        elif old is not None and int(old["stamp"]) == stamp and old["file"] is not None:
            entry = dict(old)
        else:
            entry = {"chunk": chunk, "stamp": stamp}
            to_write.append(chunk)
        entry["slots"] = stop - start
        entries.append(entry)
    # compress a few chunks at a time in threads (zlib lets go of the GIL), write them one by one in order
    workers = _workers(len(to_write))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for first in range(0, len(to_write), workers):
            window = to_write[first : first + workers]
            for chunk, (blocks, crc, size) in zip(window, pool.map(lambda c: _compress(replay, c), window)):
                name = chunk_file_name(chunk, int(entries[chunk]["stamp"]), crc)

                def write_blocks(fh, blocks=blocks):
                    for block in blocks:
                        fh.write(block)

                write_with(folder / name, write_blocks)
                entries[chunk].update(file=name, crc32=crc, bytes=size)
    fsync_dir(folder)
    return {**layout, "chunks": entries}


def _workers(jobs: int) -> int:
    return max(1, min(jobs, _MAX_THREADS, os.cpu_count() or 1))


def load_frames(replay: ReplayMemory, folder: Path, manifest: dict) -> None:
    """Fill ``replay.frames`` (and its chunk stamps) from the chunk files ``manifest`` names in ``folder``.
    A manifest of another layout, or a chunk file missing, of the wrong size or damaged, is one
    :class:`CheckpointError` line naming it."""
    folder = Path(folder)
    layout = _layout(replay)
    theirs = {key: manifest.get(key) for key in layout}
    if theirs != layout:
        raise CheckpointError(f"the checkpoint's replay frames {theirs} do not match this run's memory {layout}")
    entries = manifest["chunks"]
    if [int(e["chunk"]) for e in entries] != list(range(len(replay.chunk_stamps))):
        raise CheckpointError(f"the checkpoint's replay frame manifest does not list chunks 0..{len(entries) - 1}")
    with_file = []
    for entry in entries:
        chunk = int(entry["chunk"])
        start, stop = _chunk_range(replay, chunk)
        if entry["file"] is not None:
            with_file.append((folder / entry["file"], entry, replay.frames[start:stop]))
        elif replay.chunk_stamps[chunk] != 0:  # a fresh memory is zeros already: leave its pages untouched
            replay.frames[start:stop] = 0
    with ThreadPoolExecutor(max_workers=_workers(len(with_file))) as pool:
        for _ in pool.map(lambda job: _read_chunk(*job), with_file):
            pass  # the first failure, in chunk order, is raised here
    replay.chunk_stamps[:] = [int(entry["stamp"]) for entry in entries]


def _read_chunk(path: Path, entry: dict, target: np.ndarray) -> None:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"replay frame chunk {path} is missing") from None
    except OSError as exc:
        raise CheckpointError(f"cannot read replay frame chunk {path}: {exc.strerror or exc}") from None
    if len(data) != int(entry["bytes"]):
        raise CheckpointError(f"replay frame chunk {path} has {len(data)} bytes, the manifest says {entry['bytes']}")
    if zlib.crc32(data) != int(entry["crc32"]):
        raise CheckpointError(f"replay frame chunk {path} is damaged (its CRC-32 does not match the manifest)")
    flat = memoryview(target.reshape(-1)).cast("B")
    try:
        raw = zlib.decompress(data)
    except zlib.error as exc:
        raise CheckpointError(f"replay frame chunk {path} is damaged: {exc}") from None
    if len(raw) != flat.nbytes:
        raise CheckpointError(f"replay frame chunk {path} holds {len(raw)} bytes of frames, expected {flat.nbytes}")
    flat[:] = raw


def referenced(manifests: list[dict]) -> set[str]:
    """The chunk file names the manifests need."""
    return {e["file"] for m in manifests if m for e in m.get("chunks", ()) if e.get("file")}


def unreferenced(folder: Path, manifests: list[dict]) -> list[Path]:
    """The chunk files in ``folder`` (also leftover temporaries of a failed write) that none of ``manifests``
    names, sorted: safe to delete once those manifests' checkpoints are the only ones kept."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    keep = referenced(manifests)
    found = []
    for path in folder.iterdir():
        name = path.name
        stem = name[: -len(".tmp")] if name.endswith(".tmp") else name
        if _CHUNK_NAME.match(stem) and name not in keep:
            found.append(path)
    return sorted(found)
