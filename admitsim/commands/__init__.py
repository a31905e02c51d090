"""admitsim's commands (console scripts; ``runners/`` and ``run.py`` are thin shims of them)."""
