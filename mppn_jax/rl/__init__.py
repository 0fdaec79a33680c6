"""Policies and rollouts: the MLP and linear policies, the vmapped episode rollout that turns
parameters into objectives, and PPO with the MOPPO hybrid's settings (docs/method.md §5, §9, §10)."""
