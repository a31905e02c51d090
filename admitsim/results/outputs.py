"""What a results command wrote into a folder, so that its next call there removes its stale files.

``python -m runners.tables`` and ``python -m runners.figures`` write a file per table or figure
the runs allow, into the same folder each time: a table or figure that an earlier call wrote
and this one does not (the runs that made it were left out, ``skipped.csv`` when nothing is
skipped now, the other engine's figures) would stay beside the new ones and read as current.
Each command lists what it wrote in a hidden file in that folder, and the next call removes the
files of that list it does not write again. Nothing else is removed: a file the list does not
name (a user's, or one written before the list existed) stays.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

__all__ = ["replace_outputs"]


def replace_outputs(folder: Path | str, written: Sequence[Path], record: str) -> list[Path]:
    """Remove the files that the previous call listed in ``folder/record`` and that this call
    did not write (``written``), then list this call's files there. Returns the files removed.

    Only plain files directly in ``folder`` whose names the list holds are removed (never a
    folder, a link or a path that leaves ``folder``); a list that cannot be read or written is
    left out silently (the tables and figures are written either way)."""
    folder = Path(folder)
    here = folder.resolve()
    names = sorted({p.name for p in map(Path, written) if p.parent.resolve() == here})
    listed = folder / record
    try:
        before = listed.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        before = []
    removed: list[Path] = []
    for name in before:
        if not name or name != Path(name).name or name.startswith(".") or name in names:
            continue
        path = folder / name
        if path.is_file() and not path.is_symlink():
            try:
                path.unlink()
            except OSError:
                continue
            removed.append(path)
    try:
        listed.write_text("".join(f"{n}\n" for n in names), encoding="utf-8")
    except OSError:
        pass
    return removed
