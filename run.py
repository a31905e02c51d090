#!/usr/bin/env python
"""admitsim's command: ``python run.py exp=3 k=300`` (see admitsim/commands/run.py)."""

from admitsim.commands.run import main

if __name__ == "__main__":
    main()
