#!/usr/bin/env python
"""admitsim's command: ``python run.py exp=3 k=300`` (see runners/run.py)."""

from runners.run import main

if __name__ == "__main__":
    main()
