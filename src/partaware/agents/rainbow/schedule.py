"""Dopamine's schedules: the linearly decaying epsilon and the counter rule for updates and target syncs.

Line numbers are ``dopamine/agents/dqn/dqn_agent.py`` at D-2019 (977193d), D-HEAD's ``dopamine/tf/agents/dqn/``
in brackets. Dopamine counts ``training_steps`` once per agent step in training (:376-380, :398-403 at D-HEAD),
so every step index here is an agent (env) step, summed over the envs of a vector step.
"""

from __future__ import annotations

UPDATE = "update"
SYNC = "sync"


def epsilon(step: int, *, warmup: int, decay_steps: int, final: float) -> float:
    """``linearly_decaying_epsilon`` (:43-64 [:37-58]): 1.0 until ``warmup`` agent steps, then linear to ``final``
    over ``decay_steps`` steps, then ``final``. With Dopamine's Rainbow (warmup = min_replay_history 20,000,
    decay 250,000, final 0.01) it is 1.0 up to t = 20,000 and 0.01 from t = 270,000."""
    steps_left = decay_steps + warmup - step
    bonus = (1.0 - final) * steps_left / decay_steps
    return final + min(max(bonus, 0.0), 1.0 - final)


def due_events(
    first_step: int, num_steps: int, *, learning: bool, update_period: int, target_update_period: int
) -> list[str]:
    """What Dopamine's ``_train_step`` (:408-433 [:456-471]) does for agent steps t = first_step ..
    first_step + num_steps - 1, in order: "update" when t % update_period == 0, then "sync" when
    t % target_update_period == 0, both only while ``learning`` (replay.add_count > min_replay_history, which
    the caller evaluates after the vector step's adds).

    At one env this is Dopamine's order exactly (store, maybe train, maybe sync, count the step). With N envs the
    N transitions of a vector step are all stored before its events run; the number of updates and syncs over a
    run is the same, since the rule depends only on the step index.
    """
    if not learning:
        return []
    events: list[str] = []
    for step in range(first_step, first_step + num_steps):
        if step % update_period == 0:
            events.append(UPDATE)
        if step % target_update_period == 0:
            events.append(SYNC)
    return events
