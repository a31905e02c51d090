#!/usr/bin/env python
"""admitsim's command: ``python run.py exp=3 k=300`` (see admitsim/commands/run.py)."""

if __name__ == "__main__":
    try:
        from admitsim.commands.run import main
    except KeyboardInterrupt:  # Ctrl-C while the imports load: nothing has run
        import sys

        print("admitsim: interrupted (nothing was run)", file=sys.stderr)
        raise SystemExit(130) from None
    main()
