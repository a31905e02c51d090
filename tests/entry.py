"""Running admitsim's real entry point in the test process, and its checks as it uses them."""

from __future__ import annotations

import contextlib
import io
from typing import Sequence

from admitsim.cli import check_job, compose, one_line
from admitsim.config import ConfigError, TrialConf


def run_entry(argv: Sequence[str]) -> tuple[int, str, str]:
    """``python run.py *argv`` in this process: (exit code, stdout, stderr)."""
    from admitsim.commands.run import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(argv))
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def refusal(argv: Sequence[str]) -> str:
    """The one line the entry point refuses ``argv`` with (asserting exit code 2)."""
    code, _, err = run_entry(argv)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, (code, err)
    assert len(lines) == 1, err
    return lines[0]


def check(overrides: Sequence[str]) -> TrialConf | str:
    """A single run's checks, as the entry point makes them (composition by Hydra, then
    :func:`admitsim.cli.check_job`): the validated config, or the one line shown."""
    try:
        return check_job(compose(list(overrides), with_hydra=True))
    except ConfigError as err:
        return f"admitsim: {err}"
    except Exception as err:  # noqa: BLE001 - Hydra's errors, shown by one_line
        line = one_line(err, overrides)
        if line is None:
            raise
        return line
