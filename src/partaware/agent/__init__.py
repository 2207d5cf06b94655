"""The learner without any bonus: the policy network, PPO's losses and update, GAE, rollout storage
and the running statistics. Nothing here knows about environments or exploration bonuses."""
