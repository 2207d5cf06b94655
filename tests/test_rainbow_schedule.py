"""Dopamine's epsilon schedule and the update/sync counter rule, at one env and at eight."""

from __future__ import annotations

import pytest

from partaware.agents.rainbow.schedule import due_events, epsilon

DOPAMINE = {"warmup": 20_000, "decay_steps": 250_000, "final": 0.01}


@pytest.mark.parametrize(
    ("step", "expected"),
    [
        (0, 1.0),
        (20_000, 1.0),  # the last step of the warmup
        (20_001, 1.0 - 0.99 / 250_000),  # one step of 0.99 / 250,000 down
        (145_000, 0.505),  # half way: 0.01 + 0.99 / 2
        (270_000, 0.01),
        (10**6, 0.01),
    ],
)
def test_epsilon_at_dopamine_defaults(step, expected):
    assert epsilon(step, **DOPAMINE) == pytest.approx(expected, abs=1e-12)


def test_due_events_order_within_a_step_and_across_steps():
    # t = 0: update then sync (Dopamine trains before it syncs); t = 4 and 8: updates.
    assert (
        due_events(0, 9, learning=True, update_period=4, target_update_period=8_000)
        == ["update", "sync"] + ["update"] * 2
    )
    assert due_events(7_998, 4, learning=True, update_period=4, target_update_period=8_000) == ["update", "sync"]
    assert due_events(7_998, 4, learning=False, update_period=4, target_update_period=8_000) == []
    assert due_events(1, 3, learning=True, update_period=4, target_update_period=8_000) == []


def count_events(total_steps: int, num_envs: int, learning_starts: int, **periods: int) -> tuple[int, int]:
    """Drive due_events as the trainer does: one add per env per vector step, then the step's events."""
    adds = updates = syncs = 0
    for first in range(0, total_steps, num_envs):
        adds += num_envs
        events = due_events(first, num_envs, learning=adds > learning_starts, **periods)
        updates += events.count("update")
        syncs += events.count("sync")
    return updates, syncs


def multiples_in(low: int, high: int, period: int) -> int:
    """How many multiples of ``period`` lie in [low, high)."""
    return -(-high // period) - -(-low // period)


def test_one_env_and_eight_envs_give_the_same_updates_and_syncs_as_the_closed_form():
    """Dopamine's values over 60,000 agent steps: learning from t = 20,000 (adds > 20,000 after t's add), so
    updates at every 4th t in [20,000, 60,000) = 10,000 and syncs at 24,000, 32,000, ..., 56,000 = 5 (the first
    sync is the first multiple of 8,000 after learning starts)."""
    periods = {"update_period": 4, "target_update_period": 8_000}
    one = count_events(60_000, 1, 20_000, **periods)
    eight = count_events(60_000, 8, 20_000, **periods)
    assert one == eight == (10_000, 5)
    assert one == (multiples_in(20_000, 60_000, 4), multiples_in(20_000, 60_000, 8_000))


def test_eight_envs_differ_only_in_the_vector_step_where_learning_starts():
    """With learning_starts not a multiple of 8, the vector step that crosses it runs all its step indices'
    events (its adds are counted first): at most 8 / 4 = 2 updates more than at one env, and no other change."""
    periods = {"update_period": 4, "target_update_period": 800}
    one = count_events(4_000, 1, 101, **periods)
    eight = count_events(4_000, 8, 101, **periods)
    assert one == (multiples_in(101, 4_000, 4), multiples_in(101, 4_000, 800)) == (974, 4)
    assert eight == (multiples_in(96, 4_000, 4), 4) == (976, 4)
