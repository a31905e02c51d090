"""admitsim's Hydra launcher (``hydra/launcher: admitsim``): see :mod:`.launcher`."""
