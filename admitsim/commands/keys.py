"""``admitsim-keys`` (``python -m admitsim.commands.keys``): every config key with its type,
default, unit, bounds and meaning, generated from the declarations beside the schema's fields.

    python -m admitsim.commands.keys              # the table --help shows
    python -m admitsim.commands.keys --markdown   # the README's table (a test keeps them equal)
"""

from __future__ import annotations

import argparse
from typing import Sequence

from admitsim.cli import key_table

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="admitsim-keys", description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", action="store_true", help="a Markdown table")
    args = parser.parse_args(argv)
    print(key_table(markdown=args.markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
