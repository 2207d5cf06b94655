"""The action rules of a trained agent, one per family, drawn from a seeded generator so that a seed fixes them.

- PPO (:func:`choose_actions`): a sample from softmax(logits), as in training (``agents.ppo.learner.act``), or
  the argmax of the logits (``greedy``).
- Rainbow (:func:`epsilon_greedy`): the argmax of the Q-values with probability 1 - epsilon, else an action
  drawn uniformly, as Dopamine's evaluation acts (``epsilon_eval`` 0.001: D-2019
  ``dopamine/agents/dqn/dqn_agent.py:393-405``, ``_select_action``).
"""

from __future__ import annotations

import torch

from ..errors import CheckpointError


def _finite(values: torch.Tensor, what: str) -> None:
    if not torch.isfinite(values).all():
        raise CheckpointError(f"the {what} are not finite (a damaged checkpoint?)")


def choose_actions(logits: torch.Tensor, greedy: bool, generator: torch.Generator | None = None) -> torch.Tensor:
    """PPO's rule: argmax of the policy's logits (``greedy``), else a sample from softmax(logits), drawn from
    ``generator`` (torch's global generator when None)."""
    _finite(logits, "policy's outputs")
    if greedy:
        return logits.argmax(dim=1)
    return torch.multinomial(torch.softmax(logits.float(), dim=1), 1, generator=generator).squeeze(1)


def epsilon_greedy(q_values: torch.Tensor, epsilon: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """Rainbow's rule: for each row of ``q_values`` (B, A), a uniform random action where u < ``epsilon``
    (u ~ U[0, 1) from ``generator``), else the argmax of the row.

    Dopamine draws ``random.random() <= epsilon``; ``<`` here makes epsilon 0 exactly greedy, and the two differ
    only where u equals epsilon, a draw of probability 2**-24 at most. Both draws are made for every row, used or
    not, so the random stream (and what a seed gives) does not depend on the Q-values."""
    _finite(q_values, "network's Q-values")
    greedy = q_values.argmax(dim=1)
    if epsilon <= 0.0:
        return greedy
    rows, num_actions = q_values.shape
    explore = torch.rand(rows, generator=generator, device=q_values.device) < epsilon
    uniform = torch.randint(0, num_actions, (rows,), generator=generator, device=q_values.device)
    return torch.where(explore, uniform, greedy)
