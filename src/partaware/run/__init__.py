"""Run management that every agent family shares (PPO in ``agents/ppo`` today, a replay-based family
later): the config every entry path prepares (:mod:`.prepare`), the run directory and the files it holds
(:mod:`.rundir`), what resuming a run may change (:mod:`.resume`), the provenance a run records
(:mod:`.provenance`), the stop request a signal makes (:mod:`.signals`), the device (:mod:`.device`) and the
random number generators' state (:mod:`.rng`). Nothing here knows an agent's networks or its loop."""

from __future__ import annotations

from .prepare import prepare_config

__all__ = ["prepare_config"]
