"""The pure operators of a generation: numerics, Pareto sorting and crowding, ε-negotiation,
environmental selection, the archive, hypervolume and the other metrics, the observation
normaliser's statistics, and the ``Problem`` type they work on (docs/method.md §1–§7).

Array functions with fixed shapes and masks; nothing here knows about runs, files or envs.
"""
