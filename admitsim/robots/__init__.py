"""Robot models written from published data (no meshes, no downloads)."""

from admitsim.robots import ur5e

__all__ = ["ur5e"]
