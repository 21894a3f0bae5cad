"""The lsgis Processing provider and its algorithms."""
