"""``python -m runners.tables DIR...``: the tables command (:mod:`admitsim.commands.tables`)."""

from admitsim.commands.tables import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
