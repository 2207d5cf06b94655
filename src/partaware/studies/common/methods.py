"""The name of a method (an agent family and its exploration bonus) as every study shows it.

PPO runs keep their bonus's name (``rnd``, ``part-rnd``, ...), so the rows, legends and folders of PPO studies
read as they always did; a run of another family names it first: ``rainbow`` (no bonus, the paper's
Rainbow+epsilon-greedy baseline) or ``rainbow+<bonus>``.
"""

from __future__ import annotations

#: the family whose methods are named by their bonus alone (the paper's learner, and every run before Rainbow)
PLAIN_FAMILY = "ppo"


def method_label(agent: str | None, bonus: str | None) -> str:
    """``rnd`` for PPO with RND; ``rainbow`` for Rainbow without a bonus; ``rainbow+cts`` for Rainbow with one.
    An agent of None is PPO (a run recorded before the ``agent`` setting existed)."""
    family = agent or PLAIN_FAMILY
    name = bonus or "none"
    if family == PLAIN_FAMILY:
        return name
    return family if name == "none" else f"{family}+{name}"
