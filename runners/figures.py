"""``python -m runners.figures DIR...``: the figures command (:mod:`admitsim.commands.figures`)."""

from admitsim.commands.figures import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
