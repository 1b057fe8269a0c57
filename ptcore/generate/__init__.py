"""``pt generate``: training data from a few demonstrations (scenes drawn from the task's distribution)."""
