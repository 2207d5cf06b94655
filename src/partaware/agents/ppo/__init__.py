"""The on-policy family: reference RND's PPO with two value heads (:mod:`.policy`), its losses and update
(:mod:`.learner`), GAE (:mod:`.advantages`), rollout storage (:mod:`.storage`) and the training loop in the
order of Algorithm 1 (:mod:`.trainer`)."""
