"""pushdqn."""
