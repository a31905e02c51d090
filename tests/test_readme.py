"""The README keeps up with the tree and the declarations: its layout table names every
file, its key table is the one the declarations generate, and its quickstart is two commands
whose test command is the one CI runs."""

from __future__ import annotations

from pathlib import Path

from runners.readme_tables import README, rewrite, tracked_files

ROOT = Path(__file__).resolve().parent.parent


def test_generated_sections_are_current():
    """`python -m runners.readme_tables` would change nothing: every tracked file is in the
    layout table and the key table is what the declarations give."""
    text = README.read_text()
    assert rewrite(text) == text, "README.md is stale: run python -m runners.readme_tables"
    for f in tracked_files():
        assert f"`{f}`" in text, f


def test_quickstart_is_two_commands_and_ci_runs_its_test_command():
    """The quickstart has exactly two commands; the second ends in the test command, and
    .ci/run calls that command."""
    text = README.read_text()
    block = text.split("## Quickstart", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [ln.split("#")[0].strip() for ln in block.strip().splitlines()]
    assert len(commands) == 2 and "run.py exp=3" in commands[0]
    test_cmd = commands[1].split("&&")[-1].strip()
    assert test_cmd == "python -m pytest"
    assert any(ln.strip() == test_cmd for ln in (ROOT / ".ci" / "run").read_text().splitlines())
