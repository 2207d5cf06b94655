"""partaware: part-aware exploration bonuses (attention IDM + discrete code + RND) on PPO."""

__version__ = "0.1.0"
