"""Draw the paper's Figs. 4-6 and the sweep plots from run folders (PNG and PDF).

    python -m runners.figures outputs/multirun/2025-01-01_12-00-00
    python -m runners.figures outputs/runs/2025-01-01_12-00-00_exp3_k300 --each

Figs. 4/5 (mass estimate; actual against ideal z) for one run per paper experiment (every run
with ``--each``), Fig. 6 (z error over the critical segment) for the paper's experiments, and,
for a sweep, sag/RMSE against K and a completion map over K × payload. Files go to
``<first DIR>/figures`` or ``--out``. Bad input: one line, exit code 2.
"""

from __future__ import annotations


from admitsim.commands.tables import (
    FIGURES_RECORD,
    OneLineParser,
    Printer,
    check_out,
    load_runs,
    path_arg,
    prog_name,
    removed_note,
)

__all__ = ["FORMATS", "main"]

#: The file formats the command can write.
FORMATS = ("png", "pdf", "svg")


def main(argv: list[str] | None = None) -> int:
    """Write the figures; 0 on success, exit 2 on bad input."""
    prog = prog_name("python -m runners.figures")
    p = OneLineParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=path_arg, metavar="DIR",
                   help="run folders, sweep folders or trees of them")
    p.add_argument("--out", type=path_arg, default=None,
                   help="folder for the figures (default: <first DIR>/figures)")
    p.add_argument("--each", action="store_true", help="Figs. 4/5 for every run")
    p.add_argument("--format", default="png,pdf",
                   help=f"comma-separated formats ({', '.join(FORMATS)})")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
    args = p.parse_args(argv)
    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        p.error(f"unknown format {','.join(bad) or args.format!r} "
                f"(expected {', '.join(FORMATS)})")
    check_out(p, args.out)
    coll = load_runs(args.dirs, prog)
    from admitsim.plots import write_figures
    from admitsim.results.outputs import replace_outputs

    out = args.out or args.dirs[0] / "figures"
    files, messages = write_figures(coll, out, each=args.each, formats=formats)
    stale = replace_outputs(out, files, FIGURES_RECORD)
    say = Printer(args.quiet)
    for m in messages:
        say(f"note: {m}")
    for s in coll.skipped:
        say(f"skipped {s.path}: {s.reason}")
    say(f"{len(coll.runs)} runs read; wrote {len(files)} figure files to {out}"
        f"{removed_note(stale)}")
    return 0
