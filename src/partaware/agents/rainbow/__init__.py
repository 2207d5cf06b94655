"""The off-policy family: Dopamine's Rainbow as Taiga et al. (ICLR 2020) ran it (TF1 Dopamine, late 2019).

Modules, one job each:

- :mod:`.network`: the C51 Nature CNN with TensorFlow 'same' padding and Dopamine's initialisation;
- :mod:`.c51`: the distributional target (projection onto the fixed support), the per-sample cross-entropy,
  the prioritised-replay importance weights and the priorities written back;
- :mod:`.schedule`: Dopamine's linearly decaying epsilon and the counter rule that says which agent steps
  train and which sync the target net (the replay ratio, also with several envs per learner);
- :mod:`.sum_tree` and :mod:`.replay`: the prioritised, frame-sharing replay memory with sample-time n-step
  returns; :mod:`.replay_files`: its frame ring on disk for checkpoints;
- :mod:`.trainer`: the training loop in Dopamine's per-step order.

Sources are cited as file:line of google/dopamine at two commits: **D-2019** = ``977193d`` (TF1, the Dopamine
Taiga et al.'s code imports) and **D-HEAD** = ``5873f54``, where the TF agent moved under ``dopamine/tf/``. The
table of every value with its source is docs/usage/rainbow.md.

The TF1 Adam (epsilon-hat) it optimises with lives in :mod:`partaware.nets.tf_optim`, beside the other
shared network pieces.

Like :mod:`partaware.agents.ppo`, this family uses what lies below the agents: :mod:`partaware.run`
(config preparation, the run directory, resume, RNGs, signals), :mod:`partaware.checkpoint`,
:mod:`partaware.metrics`, the environments and their protocols, and the bonus interface. It never imports
:mod:`partaware.agents.ppo`, and ppo never imports it (an import-linter independence contract checks this).
"""
