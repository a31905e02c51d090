r"""The signals that stop a trial or a sweep as Ctrl-C does: the arm stopped, the data kept.

Read by :class:`admitsim.trial._Interrupt` and :class:`admitsim.commands.run.SweepInterrupt`.
SIGHUP (the terminal or the SSH session went away) is among them: its default action ended
the process with the arm still moving and nothing written, the controller's watchdog the only
stop. Under ``nohup`` (SIGHUP ignored) it stays ignored. SIGQUIT (Ctrl-\) is left to its
default, the way out of a process wedged in C code, which no Python handler can answer (the
controller's watchdog then stops the arm). A module of its own, so that the sweep's process
need not import the trial's modules for it.
"""

from __future__ import annotations

import contextlib
import os
import signal

__all__ = ["KEEP_IGNORED", "NO_MORE_JOBS", "RUNNING", "STOP_SIGNALS", "WORKERS_END",
           "forked_workers", "held", "holding", "install", "note", "say", "stop_starting_jobs",
           "sweep_state", "sweep_stopping", "take_noted", "worker_handler"]

STOP_SIGNALS: tuple[int, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
#: Left ignored where the process was started ignoring them (``nohup`` ignores SIGHUP).
KEEP_IGNORED: tuple[int, ...] = tuple(getattr(signal, name) for name in ("SIGHUP",)
                                      if hasattr(signal, name))


def install(handler) -> dict[int, object]:
    """Set ``handler`` for each of :data:`STOP_SIGNALS` (the main thread only: elsewhere
    nothing) but a :data:`KEEP_IGNORED` one that is ignored; returns the handlers replaced,
    for ``signal.signal`` to put back."""
    old: dict[int, object] = {}
    for sig in STOP_SIGNALS:
        if sig in KEEP_IGNORED and signal.getsignal(sig) == signal.SIG_IGN:
            continue
        try:
            old[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread
            pass
    return old


def say(line: str) -> None:
    """Print a line to stderr where it can be: after SIGHUP the terminal is gone, and the
    write's error (EIO) must not end a stop in progress."""
    import sys

    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


_held = 0


@contextlib.contextmanager
def held():
    """Within this block a stop signal is only noted by admitsim's handlers, never raised as
    ``KeyboardInterrupt``: for a clean-up that must run to its end, such as closing a robot's
    connections (each of its steps bounded in time). A signal that arrives here is noted, and
    the trial passes it on once its own handlers are put back (``_Interrupt.restore``). Main
    thread only, where Python runs signal handlers; nestable."""
    global _held
    _held += 1
    try:
        yield
    finally:
        _held -= 1


def holding() -> bool:
    """Inside :func:`held`."""
    return _held > 0


_noted: list[int] = []

#: The pids of a sweep's workers forked from this process while they run (admitsim's
#: launcher, ``hydra.launcher.start_method=fork``): the sweep's handler passes a stop signal
#: on to them (:func:`admitsim.commands.run.sweep_workers`).
forked_workers: set[int] = set()

#: What the sweep's process asks of its forked workers (:func:`sweep_stopping`):
#: nothing; start no more jobs (a job failed: the running ones end as they would); end after
#: the running trial (a worker died, and the pool with it).
RUNNING, NO_MORE_JOBS, WORKERS_END = 0, 1, 2
#: While a sweep's workers are forks of this process: a byte of memory the workers share with
#: it (admitsim's launcher makes it before it forks them), holding one of the three above.
sweep_state = None


def stop_starting_jobs() -> None:
    """A job of this sweep failed (outside its trial): where the workers are forked, none
    starts another job (:data:`NO_MORE_JOBS`). Called by the worker whose job failed, before
    its error reaches the sweep's process, so that no worker starts a job in between."""
    state = sweep_state
    if state is not None and state.value == RUNNING:
        state.value = NO_MORE_JOBS


def sweep_stopping() -> int:
    """What the sweep's process asks of this forked worker now: :data:`RUNNING` (also where
    no workers are forked), :data:`NO_MORE_JOBS` or :data:`WORKERS_END`."""
    state = sweep_state
    return RUNNING if state is None else int(state.value)


def note(signum: int, _frame=None) -> None:
    """A handler that only notes a stop signal, for a process that must outlive one it is not
    ready to act on: a sweep's worker between its trials (hydra_plugins/admitsim_launcher).
    The trial its job is about to start takes it (:func:`take_noted`); the launcher drops
    older ones when a job starts."""
    _noted.append(signum)


def take_noted() -> int | None:
    """The first stop signal :func:`note` noted since the last call, or None; forgets them."""
    first = _noted[0] if _noted else None
    _noted.clear()
    return first


def worker_handler(parent: int):
    """The stop-signal handler of a sweep's worker outside its trials: the signal is noted
    (:func:`note`) for the trial its job is about to start, and the sweep's process,
    ``parent``, which a group's signal reaches too, acts on it. Once ``parent`` is gone
    (killed), nothing would ever collect the worker's work, and the signal takes its default
    action: a plain ``kill`` ends an orphan. So it does in a forked worker that its sweep
    asked to end (:data:`WORKERS_END`)."""

    def handle(signum: int, frame) -> None:
        if os.getppid() != parent or sweep_stopping() == WORKERS_END:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        note(signum, frame)

    return handle
