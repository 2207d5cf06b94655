"""The replay frame ring on disk: exact round trip, incremental saves to new names, damage and a full disk."""

from __future__ import annotations

import errno
import json

import numpy as np
import pytest

from partaware.agents.rainbow import replay_files
from partaware.agents.rainbow.replay import ReplayMemory
from partaware.errors import CheckpointError, WriteError

CHUNK = 32


def _memory(seed: int = 0) -> ReplayMemory:
    # 4 streams x 50 slots = 200 slots in 7 chunks of 32 (the last one short)
    return ReplayMemory(200, 4, n_step=3, gamma=0.99, seed=seed, frame_shape=(5, 6), chunk_slots=CHUNK)


def _add(replay: ReplayMemory, steps: int, rng: np.random.Generator) -> None:
    for _ in range(steps):
        n = replay.num_streams
        replay.add(
            rng.integers(1, 256, size=(n, *replay.frame_shape), dtype=np.uint8),
            rng.integers(0, 6, size=n),
            rng.integers(-1, 2, size=n).astype(np.float32),
            rng.random(n) < 0.1,
        )


def _restored(replay: ReplayMemory, folder, manifest) -> ReplayMemory:
    fresh = _memory(seed=99)
    fresh.load_state_dict(replay.state_dict())
    replay_files.load_frames(fresh, folder, manifest)
    return fresh


def test_save_and_load_give_identical_arrays_and_next_samples(tmp_path):
    replay = _memory()
    _add(replay, 80, np.random.default_rng(0))
    replay.sample(32)
    manifest = replay_files.save_frames(replay, tmp_path, None)
    assert json.loads(json.dumps(manifest)) == manifest, "the manifest is JSON-able"
    assert [e["slots"] for e in manifest["chunks"]] == [32] * 6 + [8]
    fresh = _restored(replay, tmp_path, manifest)
    np.testing.assert_array_equal(fresh.frames, replay.frames)
    np.testing.assert_array_equal(fresh.chunk_stamps, replay.chunk_stamps)
    for _ in range(3):
        a, b = replay.sample(32), fresh.sample(32)
        for field in ("indices", "states", "actions", "returns", "next_states", "terminals", "probabilities"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_chunks_never_written_have_no_file(tmp_path):
    replay = _memory()
    _add(replay, 2, np.random.default_rng(1))  # 4 slots per stream: chunks 0, 1 (stream 1 at 50), 3, 4
    manifest = replay_files.save_frames(replay, tmp_path, None)
    with_file = [e["chunk"] for e in manifest["chunks"] if e["file"]]
    assert with_file == [0, 1, 3, 4]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(e["file"] for e in manifest["chunks"] if e["file"])
    fresh = _restored(replay, tmp_path, manifest)
    np.testing.assert_array_equal(fresh.frames, replay.frames)


def test_an_incremental_save_rewrites_only_the_chunks_written_since_to_new_names(tmp_path, monkeypatch):
    replay = _memory()
    rng = np.random.default_rng(2)
    _add(replay, 60, rng)
    first = replay_files.save_frames(replay, tmp_path, None)
    first_files = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    written = []
    real_write_with = replay_files.write_with

    def recording_write_with(path, writer, **kwargs):
        written.append(path.name)
        return real_write_with(path, writer, **kwargs)

    monkeypatch.setattr(replay_files, "write_with", recording_write_with)
    assert replay_files.save_frames(replay, tmp_path, first) == first, "nothing changed: nothing is written"
    assert written == []
    adds_before = replay.stream_adds.copy()
    replay.add(np.full((4, 5, 6), 7, np.uint8), [0] * 4, [0.0] * 4, [False] * 4)
    slots = [s * 50 + a % 50 for s in range(4) for a in range(adds_before[s], replay.stream_adds[s])]
    dirty = sorted({slot // CHUNK for slot in slots})
    second = replay_files.save_frames(replay, tmp_path, first)
    changed = [e["chunk"] for e, old in zip(second["chunks"], first["chunks"]) if e["file"] != old["file"]]
    assert changed == dirty and len(written) == len(dirty) and len(dirty) < len(first["chunks"])
    assert all(name not in first_files for name in written), "a rewritten chunk goes to a new file"
    for name, data in first_files.items():
        assert (tmp_path / name).read_bytes() == data, "the previous manifest's files are untouched"
    np.testing.assert_array_equal(_restored(replay, tmp_path, second).frames, replay.frames)
    stale = replay_files.unreferenced(tmp_path, [second])
    assert sorted(p.name for p in stale) == sorted(first["chunks"][c]["file"] for c in dirty)
    assert replay_files.unreferenced(tmp_path, [first, second]) == []
    # an older manifest as `previous` is safe too: reuse goes by each chunk's stamp
    replay.add(np.full((4, 5, 6), 9, np.uint8), [0] * 4, [0.0] * 4, [False] * 4)
    third = replay_files.save_frames(replay, tmp_path, first)
    np.testing.assert_array_equal(_restored(replay, tmp_path, third).frames, replay.frames)


def _saved(tmp_path):
    replay = _memory()
    _add(replay, 60, np.random.default_rng(3))
    return replay, replay_files.save_frames(replay, tmp_path, None)


def _one_line_error(replay, tmp_path, manifest, match: str) -> str:
    with pytest.raises(CheckpointError, match=match) as caught:
        replay_files.load_frames(_memory(), tmp_path, manifest)
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_a_damaged_chunk_is_one_checkpoint_error_naming_it(tmp_path):
    replay, manifest = _saved(tmp_path)
    name = manifest["chunks"][2]["file"]
    data = bytearray((tmp_path / name).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / name).write_bytes(bytes(data))
    assert name in _one_line_error(replay, tmp_path, manifest, "damaged")


def test_a_truncated_or_missing_chunk_is_one_checkpoint_error_naming_it(tmp_path):
    replay, manifest = _saved(tmp_path)
    truncated, missing = manifest["chunks"][1]["file"], manifest["chunks"][4]["file"]
    path = tmp_path / truncated
    path.write_bytes(path.read_bytes()[:-5])
    assert truncated in _one_line_error(replay, tmp_path, manifest, "bytes")
    path.unlink()
    (tmp_path / missing).unlink()
    assert truncated in _one_line_error(replay, tmp_path, manifest, "missing")


def test_a_manifest_of_another_layout_is_refused(tmp_path):
    replay, manifest = _saved(tmp_path)
    other = ReplayMemory(200, 4, n_step=3, gamma=0.99, frame_shape=(5, 7), chunk_slots=CHUNK)
    with pytest.raises(CheckpointError, match="do not match"):
        replay_files.load_frames(other, tmp_path, manifest)


def test_a_full_disk_raises_write_error_and_keeps_the_previous_files(tmp_path, monkeypatch):
    replay = _memory()
    rng = np.random.default_rng(4)
    _add(replay, 60, rng)
    first = replay_files.save_frames(replay, tmp_path, None)
    frames_then = replay.frames.copy()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    _add(replay, 40, rng)  # every chunk changes
    real_write_with = replay_files.write_with
    writes = []

    class FullDisk:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            if len(writes) > 1:  # the first chunk goes through, the second finds the disk full
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.fh.write(data)

    def full_disk_write_with(path, writer, **kwargs):
        writes.append(path)
        return real_write_with(path, lambda fh: writer(FullDisk(fh)), **kwargs)

    monkeypatch.setattr(replay_files, "write_with", full_disk_write_with)
    with pytest.raises(WriteError, match="No space left on device") as caught:
        replay_files.save_frames(replay, tmp_path, first)
    assert str(writes[1]) in str(caught.value) and caught.value.errno == errno.ENOSPC
    for name, data in before.items():
        assert (tmp_path / name).read_bytes() == data
    assert not list(tmp_path.glob("*.tmp")), "the failed write leaves no temporary file"
    restored = _memory()
    replay_files.load_frames(restored, tmp_path, first)
    np.testing.assert_array_equal(restored.frames, frames_then)
    # the file that did get written belongs to no manifest: rotation deletes it
    assert replay_files.unreferenced(tmp_path, [first]) == [writes[0]]
