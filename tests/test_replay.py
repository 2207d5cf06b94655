"""The frame-sharing prioritized replay memory against a plain model of what it was given.

The model keeps, per stream, the list of every transition added (padding included) with its episode and step,
and computes from it what Dopamine's buffer must return: which indices are valid, the env-style zero-filled
stacks, the n-step returns cut at a terminal.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from partaware.agents.rainbow.replay import ReplayMemory, ReplaySamplingError
from partaware.errors import CheckpointError, ConfigError

GAMMA = 0.9
STACK = 4


def _frame(stream: int, episode: int, step: int) -> np.ndarray:
    """A frame that says where it came from; never all zeros (the padding frame is)."""
    return np.array([stream + 1, episode + 1, step + 1], dtype=np.uint8)


class Model:
    """What was added, in order, per stream, as (frame, action, reward, terminal, episode, step); padding has
    episode -1."""

    def __init__(self, num_streams: int):
        self.items: list[list[tuple]] = [[] for _ in range(num_streams)]
        self.episode = [0] * num_streams
        self.step = [0] * num_streams

    def add(self, stream: int, action: int, reward: float, terminal: bool) -> np.ndarray:
        items = self.items[stream]
        if self.step[stream] == 0:
            items += [(np.zeros(3, np.uint8), 0, 0.0, False, -1, -1)] * (STACK - 1)
        frame = _frame(stream, self.episode[stream], self.step[stream])
        items.append((frame, action, reward, terminal, self.episode[stream], self.step[stream]))
        if terminal:
            self.episode[stream] += 1
            self.step[stream] = 0
        else:
            self.step[stream] += 1
        return frame

    def item_at(self, replay: ReplayMemory, index: int) -> int:
        """The position in its stream's list of the transition slot ``index`` holds now."""
        stream, local = divmod(index, replay.segment_size)
        adds = len(self.items[stream])
        newest = adds - 1 - (adds - 1 - local) % replay.segment_size
        assert newest >= 0
        return newest

    def valid(self, replay: ReplayMemory, index: int) -> bool:
        """Dopamine's rule, stated on the list: the stack and the n-step window plus next stack lie inside
        what the segment still holds, outside the write head's invalid range, and no terminal sits in the
        stack's first stack-1 positions."""
        stream, local = divmod(index, replay.segment_size)
        items = self.items[stream]
        adds = len(items)
        if local >= adds:
            return False
        t = self.item_at(replay, index)
        lowest = max(STACK - 1, adds - replay.segment_size + STACK)
        if not lowest <= t <= adds - replay.n_step - 1:
            return False
        return not any(items[k][3] for k in range(t - STACK + 1, t))

    def env_stack(self, stream: int, t: int) -> np.ndarray:
        """The zero-filled stack the env showed at transition t (an episode's own frames only)."""
        episode, step = self.items[stream][t][4], self.items[stream][t][5]
        stack = np.zeros((STACK, 3), np.uint8)
        for back in range(min(step, STACK - 1) + 1):
            stack[STACK - 1 - back] = _frame(stream, episode, step - back)
        return stack


def _fill(replay: ReplayMemory, model: Model, steps: int, rng: np.random.Generator, p_end: float = 0.1):
    for _ in range(steps):
        frames, actions, rewards, terminals = [], [], [], []
        for s in range(replay.num_streams):
            action, reward, terminal = int(rng.integers(6)), float(rng.integers(-1, 2)), bool(rng.random() < p_end)
            frames.append(model.add(s, action, reward, terminal))
            actions.append(action)
            rewards.append(reward)
            terminals.append(terminal)
        replay.add(np.stack(frames), actions, np.asarray(rewards, np.float32), terminals)


def _check_sample(replay: ReplayMemory, model: Model, sample) -> None:
    """Every field of a sample against the model."""
    for b, index in enumerate(sample.indices.tolist()):
        assert model.valid(replay, index), f"invalid index {index} sampled"
        stream = index // replay.segment_size
        t = model.item_at(replay, index)
        items = model.items[stream]
        assert items[t][4] >= 0, "padding sampled"
        np.testing.assert_array_equal(sample.states[b], model.env_stack(stream, t))
        assert sample.actions[b] == items[t][1]
        expected, terminal, length = 0.0, False, replay.n_step
        for k in range(replay.n_step):
            expected += GAMMA**k * items[t + k][2]
            if items[t + k][3]:
                terminal, length = True, k + 1
                break
        assert sample.returns[b] == pytest.approx(expected, rel=1e-6, abs=1e-6)
        assert sample.terminals[b] == float(terminal)
        if not terminal:
            np.testing.assert_array_equal(sample.next_states[b], model.env_stack(stream, t + length))


@pytest.mark.parametrize(
    ("capacity", "num_streams", "n_step", "steps"),
    [
        (60, 1, 3, 40),  # not full yet
        (60, 1, 3, 400),  # wrapped many times
        (60, 1, 1, 300),
        (90, 3, 3, 25),  # three streams, not full
        (90, 3, 3, 200),  # three streams, wrapped
    ],
)
def test_samples_are_valid_env_like_transitions(capacity, num_streams, n_step, steps):
    rng = np.random.default_rng(capacity + num_streams + n_step + steps)
    replay = ReplayMemory(capacity, num_streams, n_step=n_step, gamma=GAMMA, seed=1, frame_shape=(3,))
    model = Model(num_streams)
    _fill(replay, model, steps, rng)
    valid = {i for i in range(replay.slots) if model.valid(replay, i)}
    assert valid, "the fixture must leave valid transitions"
    assert {i for i in range(replay.slots) if replay.is_valid([i])[0]} == valid
    seen = set()
    for draw in range(60):
        sample = replay.sample(16)
        if draw < 15:
            _check_sample(replay, model, sample)
        else:
            assert all(model.valid(replay, i) for i in sample.indices.tolist())
        seen.update(sample.indices.tolist())
    assert seen == valid, "every valid transition is drawn sometime (no valid one is refused)"


def test_stacks_keep_checking_out_while_the_memory_wraps_with_streams_of_different_episode_lengths():
    rng = np.random.default_rng(11)
    replay = ReplayMemory(96, 3, n_step=3, gamma=GAMMA, seed=2, frame_shape=(3,))
    model = Model(3)
    for _ in range(30):
        _fill(replay, model, 7, rng, p_end=0.3)
        if any(replay.is_valid(np.arange(replay.slots))):
            _check_sample(replay, model, replay.sample(8))


def test_n_step_return_cut_at_a_terminal_by_hand():
    replay = ReplayMemory(40, 1, n_step=3, gamma=0.5, seed=0, frame_shape=(3,))
    model = Model(1)
    # slots 0-2: padding; episode 0 at 3-6 (r = 1, 2, 4, 8, terminal at 6); padding 7-9; episode 1 at 10-13
    steps = [(1, False), (2, False), (4, False), (8, True), (16, False), (32, False), (64, False), (128, False)]
    for reward, terminal in steps:
        replay.add(model.add(0, 1, reward, terminal)[None], [1], [reward], [terminal])
    sample = replay.transitions([3, 4, 5, 6, 10])
    assert sample.returns.tolist() == [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4 + 0.25 * 8, 4 + 0.5 * 8, 8, 16 + 16 + 16]
    assert sample.terminals.tolist() == [0, 1, 1, 1, 0], "a window holding a terminal is cut after it"
    np.testing.assert_array_equal(sample.next_states[0], [[1, 1, 1], [1, 1, 2], [1, 1, 3], [1, 1, 4]])
    # episode 1's first frame (slot 10) has the env's zero-filled stack, its next state too
    np.testing.assert_array_equal(replay.stack(10), [[0, 0, 0]] * 3 + [[1, 2, 1]])
    np.testing.assert_array_equal(replay.stack(11), [[0, 0, 0]] * 2 + [[1, 2, 1], [1, 2, 2]])
    np.testing.assert_array_equal(sample.next_states[4], [[1, 2, 1], [1, 2, 2], [1, 2, 3], [1, 2, 4]])
    assert replay.is_valid([3, 4, 5, 6, 10]).all()
    assert not replay.is_valid([0, 1, 2, 7, 8, 9]).any(), "padding: stacks that hold the previous terminal"
    assert not replay.is_valid([11, 12, 13, 14]).any(), "window or next stack at the write head (cursor 14)"
    assert replay.add_count == 14 and replay.size == 14


def test_begin_episodes_cuts_every_stream_like_a_terminal():
    replay = ReplayMemory(60, 2, n_step=3, gamma=0.5, seed=0, frame_shape=(3,))
    model = Model(2)
    _fill(replay, model, 6, np.random.default_rng(0), p_end=0)  # both streams mid-episode: slots 3-8, 33-38
    replay.begin_episodes()
    assert replay.terminals[[8, 38]].tolist() == [1, 1] and replay.needs_padding.all()
    replay.begin_episodes()  # nothing more to cut
    assert replay.terminals.sum() == 2
    replay.add(np.full((2, 3), 9, np.uint8), [0, 0], [1.0, 1.0], [False, False])
    assert replay.add_count == 2 * (3 + 6 + 3 + 1), "the next add pads"
    np.testing.assert_array_equal(replay.stack(12), [[0, 0, 0]] * 3 + [[9, 9, 9]])
    sample = replay.transitions([7])
    assert sample.terminals[0] == 1.0 and sample.returns[0] == pytest.approx(
        model.items[0][7][2] + 0.5 * model.items[0][8][2]
    )


def test_new_items_get_max_recorded_and_padding_gets_zero():
    replay = ReplayMemory(50, 1, n_step=1, gamma=GAMMA, seed=0, frame_shape=(3,))
    model = Model(1)
    _fill(replay, model, 1, np.random.default_rng(0), p_end=0)
    assert replay.get_priorities([0, 1, 2, 3]).tolist() == [0, 0, 0, 1.0]
    replay.set_priorities([3, 3], [7.0, 2.0])
    assert replay.get_priorities([3])[0] == 2.0, "last wins"
    replay.add(np.ones((1, 3), np.uint8), [0], [0.0], [True])
    assert replay.get_priorities([4])[0] == 7.0, "the max ever recorded, not the current max"
    replay.add(np.ones((1, 3), np.uint8), [0], [0.0], [False])
    assert replay.get_priorities([5, 6, 7, 8]).tolist() == [0, 0, 0, 7.0]
    assert replay.add_count == 9


def test_sampling_frequencies_follow_the_stored_priorities():
    replay = ReplayMemory(64, 1, n_step=1, gamma=GAMMA, seed=5, frame_shape=(3,))
    model = Model(1)
    _fill(replay, model, 64, np.random.default_rng(1), p_end=0)  # one long episode, wrapped once
    valid = np.flatnonzero(replay.is_valid(np.arange(64)))
    priorities = np.random.default_rng(2).uniform(0.1, 3.0, size=valid.size)
    replay.set_priorities(np.arange(64), np.zeros(64))  # invalid slots at 0, so no draw is redrawn
    replay.set_priorities(valid, priorities)
    counts = np.zeros(64)
    batches = 500
    for _ in range(batches):
        sample = replay.sample(32)
        np.testing.assert_array_equal(sample.probabilities, replay.get_priorities(sample.indices))
        np.add.at(counts, sample.indices, 1)
    assert counts.sum() == counts[valid].sum()
    expected = priorities / priorities.sum() * batches * 32
    assert stats.chisquare(counts[valid], expected).pvalue > 0.001


def test_padding_is_never_drawn_even_when_most_of_the_mass_is_elsewhere():
    replay = ReplayMemory(200, 2, n_step=3, gamma=GAMMA, seed=3, frame_shape=(3,))
    model = Model(2)
    _fill(replay, model, 150, np.random.default_rng(3), p_end=0.25)
    padding = [
        s * replay.segment_size + local
        for s in range(2)
        for local in range(replay.segment_size)
        if model.items[s][model.item_at(replay, s * replay.segment_size + local)][4] < 0
    ]
    assert padding and not replay.get_priorities(padding).any()
    drawn = np.concatenate([replay.sample(32).indices for _ in range(100)])
    assert not set(drawn.tolist()) & set(padding)


def test_frames_are_stored_once():
    replay = ReplayMemory(1000, 2, n_step=3, gamma=0.99, seed=0)
    assert replay.frames.shape == (1000, 84, 84) and replay.frames.dtype == np.uint8
    others = [a for a in vars(replay).values() if isinstance(a, np.ndarray) and a is not replay.frames]
    assert sum(a.nbytes for a in others) < 1000 * 16, "no second copy of the frames (stacks, next states)"
    assert replay.stack(5).shape == (4, 84, 84)


def test_state_dict_round_trip_gives_the_same_next_samples():
    rng = np.random.default_rng(4)
    replay = ReplayMemory(90, 3, n_step=3, gamma=GAMMA, seed=9, frame_shape=(3,))
    _fill(replay, Model(3), 70, rng)
    replay.sample(32)  # the RNG has moved
    state = replay.state_dict()
    other = ReplayMemory(90, 3, n_step=3, gamma=GAMMA, seed=123, frame_shape=(3,))
    other.frames[:] = replay.frames  # the frames travel through replay_files
    other.load_state_dict(state)
    for _ in range(3):
        a, b = replay.sample(32), other.sample(32)
        for field in ("indices", "states", "actions", "returns", "next_states", "terminals", "probabilities"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert other.add_count == replay.add_count and other.tree.max_recorded == replay.tree.max_recorded
    with pytest.raises(CheckpointError, match="does not match"):
        ReplayMemory(93, 3, n_step=3, gamma=GAMMA, frame_shape=(3,)).load_state_dict(state)


def test_sampling_fails_in_one_line_when_nothing_valid_is_there():
    replay = ReplayMemory(40, 1, n_step=3, gamma=GAMMA, seed=0, frame_shape=(3,))
    with pytest.raises(ReplaySamplingError, match="no transition"):
        replay.sample(4)
    replay.add(np.ones((1, 3), np.uint8), [0], [0.0], [False])  # priority 1 but within the write head's range
    with pytest.raises(ReplaySamplingError, match="1000 attempts"):
        replay.sample(4)


def test_bad_shapes_and_capacities_are_refused():
    with pytest.raises(ConfigError, match="slots per stream"):
        ReplayMemory(20, 2, n_step=3, gamma=GAMMA)
    replay = ReplayMemory(40, 2, n_step=3, gamma=GAMMA, frame_shape=(3,))
    with pytest.raises(ValueError, match="frames of shape"):
        replay.add(np.ones((1, 3), np.uint8), [0], [0.0], [False])
