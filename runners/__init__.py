"""Command-line entry points of admitsim (Hydra apps and tools)."""
