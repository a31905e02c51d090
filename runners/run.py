"""``python -m runners.run``: the same command as ``python run.py`` and ``admitsim-run``
(:mod:`admitsim.commands.run`)."""

from admitsim.commands.run import main

if __name__ == "__main__":
    main()
