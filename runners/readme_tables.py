"""Rewrite the README's generated sections: the project layout (every tracked file with the
first sentence of its docstring, or a line given here) and the table of every config key.

    python -m runners.readme_tables          # rewrite README.md in place
    python -m runners.readme_tables --check  # exit 1 if README.md is not up to date

``tests/test_readme.py`` runs the check, so the README cannot drift from the tree or from the
keys' declarations.
"""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"

#: Files without a docstring of their own.
LINES = {
    ".ci/run": "CI: installs from the registries, checks that a non-editable install runs exp 3, "
               "runs the test command",
    ".gitignore": "run folders, caches and build files stay out of git",
    "CITATION.cff": "how to cite the paper (and admitsim)",
    "LICENSE": "MIT",
    "README.md": "this guide",
    "pyproject.toml": "the package: dependencies, extras, console scripts, package data (conf/), "
                      "pytest markers",
    "outputs/.gitkeep": "keeps the (ignored) run-folder root in git",
    "outputs/README.md": "what lands in outputs/",
    "conf/config.yaml": "the primary config: defaults, the paper's presets (Table 1), run-folder "
                        "names, the check callback",
    "conf/hydra/help/admitsim.yaml": "the --help template (its key table is generated)",
}


def tracked_files() -> list[str]:
    """The files git tracks or would add (not ignored)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return sorted(f for f in set(out.split()) if (ROOT / f).is_file())


def _first_sentence(path: Path) -> str:
    try:
        text = ast.get_docstring(ast.parse(path.read_text())) or ""
    except (SyntaxError, UnicodeDecodeError):
        text = ""
    para = " ".join(text.strip().split("\n\n")[0].split())
    return para


def what(f: str) -> str:
    """One line about a file."""
    path = ROOT / f
    if f in LINES:
        line = LINES[f]
    elif f.endswith(".py"):
        line = _first_sentence(path) or ("package marker" if f.endswith("__init__.py") else "")
    elif f.endswith(".png"):
        line = "a figure shown in this README or in the page beside it"
    elif f.endswith(".md"):
        first = path.read_text().splitlines()[:1]
        line = first[0].lstrip("# ") if first else ""
    elif f.endswith(".yaml"):
        # The first comment that is not Hydra's package header.
        first = [ln for ln in path.read_text().splitlines()
                 if ln.startswith("#") and not ln.startswith("# @package")][:1]
        line = first[0].lstrip("# ") if first else "config"
    else:
        line = ""
    line = line.replace("|", "\\|")
    return line if len(line) <= 160 else line[:157] + "..."


def layout_table() -> str:
    rows = ["| file | what it is |", "|---|---|"]
    rows += [f"| `{f}` | {what(f)} |" for f in tracked_files()]
    return "\n".join(rows)


def keys_table() -> str:
    from admitsim.cli import key_table

    return key_table(markdown=True)


SECTIONS = {"layout": layout_table, "keys": keys_table}


def rewrite(text: str) -> str:
    for name, make in SECTIONS.items():
        begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
        a, b = text.index(begin) + len(begin), text.index(end)
        text = text[:a] + "\n" + make() + "\n" + text[b:]
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m runners.readme_tables",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if README.md is stale")
    args = ap.parse_args(argv)
    old = README.read_text()
    new = rewrite(old)
    if args.check:
        if new != old:
            print("README.md is stale: run python -m runners.readme_tables", file=sys.stderr)
            return 1
        return 0
    README.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
