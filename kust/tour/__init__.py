"""Impulsive GTOC4 tours: evaluation, the bush stages and pruning (pure functions)."""
