"""What is built on the trainer: experiments, measurements and figures. Each study is independent of the
others (an import-linter contract); what they share lives in :mod:`.common`, below them.

Without reinforcement learning, on collected transitions:

- :mod:`.novelty`: does the bonus see where the agent is? (novelty ROC-AUC of familiar vs novel positions)
- :mod:`.stability`: is the code z stable where alpha and f drift while the IDM keeps learning?

Training runs and their results:

- :mod:`.sweep`: grids of ``partaware train`` runs on Ray (local by default, or a cluster)
- :mod:`.compare`: budgeted multi-seed comparisons of bonuses (coverage, first goal), run by the sweep engine
- :mod:`.bench`: where a training step's time and memory go
- :mod:`.report`: many run directories -> Fig. 12, Table II, rliable aggregates and the IDM's accuracy
- :mod:`.report_html`: the report's page, rendered from its report.json

A trained agent (loaded and played by :mod:`partaware.playback`):

- :mod:`.evaluate`: full episodes under the training protocol, scores with a bootstrap CI, video
- :mod:`.idm_accuracy`: the accuracy of attention IDMs on a test agent's transitions (Table I)
- :mod:`.heatmap`: where the agent goes (visit counts over a frame, Fig. 13-14)
- :mod:`.figures`: attention maps and codes (Fig. 7a-c)
- :mod:`.pretrain`: a trained agent's transitions and IDM pretraining (Fig. 2)

- :mod:`.common`: the shared room (transitions and their split, typed parameters, variants, the seed loop,
  the one IDM training loop, a trained agent's rollout)
"""
