"""Agent families. Each family is a package of its own (:mod:`.ppo` today) that shares everything around
the learner with the others: run directories, checkpoints, metrics, the env protocols and the bonus
interface. No family imports another (an import-linter contract says so)."""
