r"""The signals that stop a trial or a sweep as Ctrl-C does: the arm stopped, the data kept.

Read by :class:`admitsim.trial._Interrupt` and :class:`admitsim.commands.run.SweepInterrupt`.
SIGHUP (the terminal or the SSH session went away) and SIGQUIT (Ctrl-\) are among them:
their default actions ended the process with the arm still moving and nothing written, the
controller's watchdog the only stop. A module of its own, so that the sweep's process need
not import the trial's modules for it.
"""

from __future__ import annotations

import contextlib
import signal

__all__ = ["STOP_SIGNALS", "held", "holding"]

STOP_SIGNALS: tuple[int, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")
    if hasattr(signal, name))

_held = 0


@contextlib.contextmanager
def held():
    """Within this block a stop signal is only noted by admitsim's handlers, never raised as
    ``KeyboardInterrupt``: for a clean-up that must run to its end, such as closing a robot's
    connections (each of its steps bounded in time). A signal that arrives here is acted on
    when the code after the block reads it (the trial's flag). Main thread only, where
    Python runs signal handlers; nestable."""
    global _held
    _held += 1
    try:
        yield
    finally:
        _held -= 1


def holding() -> bool:
    """Inside :func:`held`."""
    return _held > 0
