"""Rebuild the paper's Tables 2 and 3 (and a sweep table) from run folders.

    python -m runners.tables outputs/multirun/2025-01-01_12-00-00
    python -m runners.tables outputs/runs outputs/multirun --out results/ --figures

Reads only what the runs wrote (:mod:`admitsim.results`); never runs a trial. Prints the tables
as Markdown and writes ``tables.md`` and ``table2|table3|sweep .md/.tex/.csv``, ``runs.csv``
(and ``skipped.csv``) into the first folder or ``--out``; ``--figures`` also writes the figures
(as ``python -m runners.figures``) into ``<out>/figures``. Bad input: one line, exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pandas and the results load only once the arguments are good
    from admitsim.results import Collection

__all__ = ["FIGURES_RECORD", "TABLES_RECORD", "OneLineParser", "Printer", "check_out",
           "load_runs", "main", "parser", "path_arg", "prog_name", "removed_note"]


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit code 2, like the rest of
    admitsim (argparse's own prints the usage first)."""

    def error(self, message: str):
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)


def path_arg(text: str) -> Path:
    """An argparse ``type`` for a folder: ``Path("")`` would be the current folder, which an
    empty shell variable (``"$RUNS"``) must not silently become."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (an unset shell variable?)")
    return Path(text)


def prog_name(default: str) -> str:
    """The command's name as the user typed it: a console script's own name, else
    ``default`` (``python -m runners.tables`` runs a ``.py`` file)."""
    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    return default if not name or name.endswith(".py") or name in ("-c", "-m") else name


def parser(prog: str) -> argparse.ArgumentParser:
    """The command line of the tables command."""
    p = OneLineParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=path_arg, metavar="DIR",
                   help="run folders, sweep folders or trees of them")
    p.add_argument("--out", type=path_arg, default=None,
                   help="folder for the files (default: the first DIR)")
    p.add_argument("--figures", action="store_true",
                   help="also write the figures into <out>/figures")
    p.add_argument("--each", action="store_true",
                   help="with --figures: Figs. 4/5 for every run, not one per experiment")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
    return p


def check_out(p: argparse.ArgumentParser, out: Path | None) -> None:
    """``--out`` can be a folder to write into, or one line and exit 2."""
    from admitsim.recorder import folder_problem

    why = None if out is None else folder_problem(out)
    if why is not None:
        p.error(f"--out {out}: {why}")


def load_runs(dirs: Sequence[Path], prog: str) -> Collection:
    """Collect the runs under ``dirs``, or exit 2 with one line when there are none."""
    from admitsim.results import collect

    for d in dirs:
        if not d.is_dir():
            print(f"{prog}: no such folder: {d}", file=sys.stderr)
            raise SystemExit(2)
    coll = collect(dirs)
    where = ", ".join(str(d) for d in dirs)
    if not coll.runs and not coll.skipped:
        print(f"{prog}: no run folders under {where}", file=sys.stderr)
        raise SystemExit(2)
    if not coll.runs:
        s = coll.skipped[0]
        print(f"{prog}: no readable runs under {where}: {len(coll.skipped)} skipped "
              f"(first: {s.path}: {s.reason})", file=sys.stderr)
        raise SystemExit(2)
    return coll


def main(argv: list[str] | None = None) -> int:
    """Write the tables (and with ``--figures`` the figures); 0 on success, exit 2 on bad
    input."""
    prog = prog_name("python -m runners.tables")
    p = parser(prog)
    args = p.parse_args(argv)
    check_out(p, args.out)
    coll = load_runs(args.dirs, prog)
    from admitsim.results import write_tables
    from admitsim.results.outputs import replace_outputs

    out = args.out or args.dirs[0]
    report, files = write_tables(coll, out)
    stale = replace_outputs(out, files, TABLES_RECORD)
    say = Printer(args.quiet)
    say(report)
    say(f"wrote {len(files)} files to {out}{removed_note(stale)}")
    if args.figures:
        from admitsim.plots import write_figures

        figs, messages = write_figures(coll, Path(out) / "figures", each=args.each)
        stale = replace_outputs(Path(out) / "figures", figs, FIGURES_RECORD)
        for m in messages:
            say(f"note: {m}")
        say(f"wrote {len(figs)} figure files to {Path(out) / 'figures'}{removed_note(stale)}")
    return 0


#: The hidden files in which the tables and the figures list what they wrote
#: (:func:`admitsim.results.outputs.replace_outputs`).
TABLES_RECORD = ".admitsim-tables"
FIGURES_RECORD = ".admitsim-figures"


def removed_note(removed: Sequence[Path]) -> str:
    """``; removed N files an earlier call wrote (a.md, b.csv)`` or nothing."""
    if not removed:
        return ""
    names = ", ".join(p.name for p in removed[:6]) + (", ..." if len(removed) > 6 else "")
    return (f"; removed {len(removed)} file{'s' * (len(removed) != 1)} an earlier call "
            f"wrote and this one did not ({names})")


class Printer:
    """Prints to stdout unless quiet; a reader that went away (``| head``) ends the printing,
    not the command: the files are still written."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def __call__(self, text: str) -> None:
        if self.quiet:
            return
        try:
            print(text, flush=True)
        except BrokenPipeError:
            self.quiet = True
            # Python flushes stdout again at exit, into the closed pipe: point it elsewhere.
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
