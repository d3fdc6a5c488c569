"""maskrg."""
