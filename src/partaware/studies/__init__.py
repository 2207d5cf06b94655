"""What is built on the trainer: experiments, measurements and figures.

- :mod:`.novelty`: does the bonus see where the agent is? (novelty ROC-AUC, no RL)
- :mod:`.compare`: budgeted multi-seed comparisons of bonuses (coverage, first goal), run by the sweep engine
- :mod:`.sweep`: grids of ``partaware train`` runs on Ray (local by default, or a cluster)
- :mod:`.bench`: where a training step's time and memory go
- :mod:`.figures`: attention maps and codes (Fig. 7a-c), learning curves
- :mod:`.pretrain`: a trained agent's transitions and IDM pretraining (Fig. 2)
"""
