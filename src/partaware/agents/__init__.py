"""Agent families. Each family is a package of its own (:mod:`.ppo`, :mod:`.rainbow`) that shares everything
around the learner with the others: run directories, checkpoints, metrics, the env protocols and the bonus
interface. No family imports another (an import-linter contract says so); :func:`trainer_class` is the one
place that names them all, so the CLI, the API and the studies build any family's trainer the same way."""

from __future__ import annotations

__all__ = ["AGENT_FAMILIES", "trainer_class"]

#: the families :func:`trainer_class` builds (``config.AGENTS`` holds the same names and each one's protocol)
AGENT_FAMILIES = ("ppo", "rainbow")


def trainer_class(agent: str) -> type:
    """The trainer of the agent family ``agent`` (``TrainConfig.agent``), imported only when asked for, so a PPO
    run never loads Rainbow's code (nor the reverse) and importing this package costs nothing. Every trainer
    takes ``(cfg, env=None, resume=False, overwrite=False, stop=None)`` and offers ``train()``, ``iterate()``,
    ``cfg``, ``env``, ``run_dir``, ``device``, ``global_step``, ``iteration`` and ``stopped_by``. An unknown
    family is a one-line :class:`~partaware.errors.ConfigError` (``config.validate`` refuses one first)."""
    if agent == "ppo":
        from .ppo.trainer import Trainer

        return Trainer
    if agent == "rainbow":
        from .rainbow.trainer import RainbowTrainer

        return RainbowTrainer
    from ..errors import ConfigError

    raise ConfigError(f"--agent {agent!r}: choose from {', '.join(AGENT_FAMILIES)}")
