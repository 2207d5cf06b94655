"""Playing a trained agent after training: the shared layer of ``eval``, ``idm-accuracy``, ``heatmap``,
``attention`` and ``pretrain-idm``.

- :mod:`.agent`: :func:`load_agent` rebuilds what a training checkpoint holds (the config, and for a PPO run
  the policy and, where asked, the bonus's attention IDM; for a Rainbow run the online network), in the
  precision the run trained in where this device has it;
- :mod:`.acting`: each family's action rule (PPO: sample the policy or take its argmax; Rainbow:
  epsilon-greedy at ``epsilon_eval``), which :meth:`Agent.act` applies;
- :mod:`.episodes`: :func:`play` runs full episodes of it under the run's own protocol and records what
  the commands above need;
- :mod:`.sample`: the uniform sample of transitions :func:`play` keeps.

The env is rebuilt from the run's config by ``envs.make_env`` (a paper game, SpriteMaze, or the user's
gymnasium id or ``module:factory`` the run was trained on), so the protocol is the training one
(docs/protocol.md, Environment protocol).
"""

from __future__ import annotations

from .acting import choose_actions, epsilon_greedy
from .agent import Agent, agent_from_state, load_agent, load_checkpoint_agent, run_dir_of
from .episodes import VIEWS, Episode, Playback, action_rule, episode_quota, play, protocol_of

__all__ = [
    "VIEWS",
    "Agent",
    "Episode",
    "Playback",
    "action_rule",
    "agent_from_state",
    "choose_actions",
    "episode_quota",
    "epsilon_greedy",
    "load_agent",
    "load_checkpoint_agent",
    "play",
    "protocol_of",
    "run_dir_of",
]
