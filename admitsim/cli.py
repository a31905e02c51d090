"""Checking a command line before Hydra runs anything.

Hydra reports its own errors (a malformed override, an unknown key or group option) in several
lines with exit code 1, and creates the run folder before the task can look at the values. To
give a user's mistake one line, exit code 2 and no run data, the entry point first composes the
config from the same ``conf/`` tree with the same overrides (every job of a sweep) and
validates it with :func:`admitsim.config.validate`; only then does it hand over to Hydra.

A sweep's checked jobs are recorded (:func:`was_checked`), so that admitsim's sweeper does not
compose them all once more, one after another, before the first job starts
(hydra_plugins/admitsim_sweeper).
"""

from __future__ import annotations

import contextlib
import re
import sys
from typing import Sequence

from admitsim import CONF_DIR
from admitsim.config import ConfigError, TrialConf, register_configs, validate

__all__ = ["UsageError", "check_command_line", "compose", "is_multirun", "was_checked"]

#: Flags after which Hydra does not run a trial (help and information only).
_NO_RUN_FLAGS = {"--help", "-h", "--hydra-help", "--info", "-i", "--version", "--cfg", "-c",
                 "--shell-completion", "-sc"}
#: Flags of Hydra's own that take a value.
_VALUE_FLAGS = {"--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd",
                "--experimental-rerun", "--package", "-p", "--info", "-i", "--cfg", "-c"}
#: Flags that make Hydra compose from another config than the one checked here.
_SOURCE_FLAGS = {"--config-path", "-cp", "--config-name", "-cn", "--config-dir", "-cd",
                 "--experimental-rerun"}
MAX_CHECKED_JOBS = 1024


class UsageError(ValueError):
    """A malformed command line. ``str(err)`` is the one line shown."""


def _split(argv: Sequence[str]) -> tuple[list[str], bool, bool]:
    """Return (overrides, multirun, runs_a_trial)."""
    overrides: list[str] = []
    multirun = False
    runs = True
    it = iter(argv)
    for a in it:
        if a in ("-m", "--multirun"):
            multirun = True
        elif a in _NO_RUN_FLAGS:
            runs = False
            if a in _VALUE_FLAGS:
                next(it, None)
        elif a in _VALUE_FLAGS:
            next(it, None)
        elif a.startswith("-"):
            runs = runs and not a.startswith("--cfg")
        else:
            overrides.append(a)
    return overrides, multirun, runs


_MISSING_GROUP = re.compile(r"Could not (?:find|load) '([^']+)/([^'/]+)'")
#: Launchers whose Hydra plugin comes with an extra of admitsim's.
_LAUNCHER_EXTRAS = {"ray": "ray", "submitit": "slurm"}
_AVAILABLE = re.compile(r"Available options in '[^']+':\n((?:\t.+\n?)+)")
_KEY_NOT_IN = re.compile(r"Key '([^']+)' is not in struct")
_COULD_NOT_OVERRIDE = re.compile(r"Could not override '([^']+)'")


def _translate_hydra_error(err: Exception, override: str | None = None) -> ConfigError | UsageError:
    msg = str(err)
    m = _MISSING_GROUP.search(msg)
    if m:
        group, option = m.groups()
        from admitsim.config import BACKEND_SCHEMAS

        avail = _AVAILABLE.search(msg)
        extra = _LAUNCHER_EXTRAS.get(option.split("_")[0]) if "launcher" in group else None
        if extra is not None and not _has_launcher_plugin(extra):
            return UsageError(f"hydra/launcher={option} needs its Hydra plugin: "
                              f'pip install -e ".[{extra}]"')
        if group == "backend":
            allowed = ", ".join(BACKEND_SCHEMAS)
        elif avail:
            allowed = ", ".join(x.strip() for x in avail.group(1).splitlines() if x.strip())
        else:
            allowed = f"an option of {group}"
        return ConfigError(group, option, f"expected one of {allowed}")
    m = _KEY_NOT_IN.search(msg) or _COULD_NOT_OVERRIDE.search(msg)
    if m:
        key = m.group(1)
        full = re.search(r"full_key: ([^\s]+)", msg)
        key = full.group(1) if full else key
        return UsageError(f"invalid config: unknown key '{key}' (see admitsim/config.py; "
                          f"add new keys with +{key}=...)")
    first = next((ln.strip() for ln in msg.splitlines() if ln.strip()), type(err).__name__)
    if "Error parsing override" in msg or "mismatched input" in msg or "no viable" in msg:
        return UsageError(f"invalid override {override!r}: expected key=value" if override
                          else f"invalid override: {first}")
    cause = err.__cause__ if err.__cause__ is not None else err
    cmsg = str(cause)
    full = re.search(r"full_key: ([^\s]+)", cmsg)
    if full:
        val = re.search(r"Value (?:'(.*?)'|(\S+)) ", cmsg)
        value = (val.group(1) if val.group(1) is not None else val.group(2)) if val else "?"
        return ConfigError(full.group(1), value, _expected(cmsg))
    return UsageError(f"invalid config: {first[:160]}")


def _with_given_value(err: ConfigError | UsageError, overrides: Sequence[str]):
    """An error whose value OmegaConf did not report shows the text the user gave."""
    if isinstance(err, ConfigError) and err.value == "?":
        for o in overrides:
            key, sep, value = o.lstrip("+~").partition("=")
            if sep and key == err.key:
                return ConfigError(err.key, value, err.allowed)
    return err


def _installed(module: str) -> bool:
    """The module can be imported (without importing it)."""
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _has_launcher_plugin(extra: str) -> bool:
    return _installed({"ray": "hydra_plugins.hydra_ray_launcher",
                       "slurm": "hydra_plugins.hydra_submitit_launcher"}[extra])


def _expected(msg: str) -> str:
    """What a type error of OmegaConf's allows, in words."""
    if "to Float" in msg or "type hint 'float'" in msg:
        return "expected a number"
    if "to Integer" in msg or "type hint 'int'" in msg:
        return "expected an integer"
    if "valid bool" in msg:
        return "expected true or false"
    if "to String" in msg:
        return "expected a string"
    first = msg.splitlines()[0] if msg else "invalid value"
    return first[:100]


def compose(overrides: Sequence[str] = (), with_hydra: bool = False) -> "DictConfig":  # noqa: F821
    """Compose ``conf/config.yaml`` with overrides, as the entry point does (no run folder).

    With ``with_hydra`` the ``hydra`` node is composed too (so ``hydra/...`` overrides are
    checked) and then removed, leaving the trial's config.
    """
    # Closed at once: a suspended generator would leave Hydra initialised, and clear it
    # whenever the collector finalises it, under another composition.
    with contextlib.closing(compose_many([overrides], with_hydra)) as configs:
        return next(configs)


def compose_many(jobs: Sequence[Sequence[str]], with_hydra: bool = False,
                 output_dirs: list | None = None):
    """Compose one config per override list, under one initialisation of Hydra (a generator:
    the error of a job is raised when that job is reached). With ``with_hydra``, the
    ``(hydra.run.dir, hydra.sweep.dir)`` of each job is appended to ``output_dirs``."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        for overrides in jobs:
            cfg = hydra_compose(config_name="config", overrides=list(overrides),
                                return_hydra_config=with_hydra)
            if with_hydra:
                if output_dirs is not None:
                    output_dirs.append(tuple(
                        _output_dir(cfg, key) for key in ("hydra.run.dir", "hydra.sweep.dir")))
                OmegaConf.set_struct(cfg, False)
                cfg.pop("hydra", None)
                OmegaConf.set_struct(cfg, True)
            yield cfg


def _jobs(overrides: list[str], multirun: bool) -> list[list[str]]:
    """The override lists of the jobs a command line runs, each as Hydra composes that job.

    A sweep is expanded by Hydra's basic sweeper itself (``BasicSweeper.split_arguments``:
    a key given twice keeps its last value, values come back normalised, ``~key`` becomes
    ``~key=null``), and each job is the command line's Hydra overrides followed by its own
    overrides, as ``load_sweep_config`` composes it. That is what lets admitsim's sweeper
    (hydra_plugins/admitsim_sweeper) skip the jobs checked here.
    """
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    parsed = []
    for o in overrides:
        try:
            parsed.append(parser.parse_override(o))
        except Exception as err:  # noqa: BLE001 - Hydra raises several types here
            raise _translate_hydra_error(err, o) from None
    if not multirun:
        for p in parsed:
            if p.is_sweep_override():
                raise UsageError(f"override {p.input_line!r} is a sweep: add -m (--multirun)")
        return [list(overrides)]
    for p in parsed:
        if p.is_sweep_override() and p.is_hydra_override():
            raise UsageError(f"override {p.input_line!r}: Hydra's own settings cannot be swept")
        if p.is_sweep_override() and not p.is_discrete_sweep():
            raise UsageError(f"override {p.input_line!r}: a sweep lists its values (a,b,c) "
                             "or is a range(start,stop,step)")
    # Hydra's own order: the Hydra overrides as given, then the one it adds for a sweep.
    hydra = [p.input_line for p in parsed if p.is_hydra_override()] + ["hydra.mode=MULTIRUN"]
    task = [p for p in parsed if not p.is_hydra_override()]
    (batch,) = BasicSweeper.split_arguments(task, max_batch_size=None)
    return [[*hydra, *job] for job in batch[:MAX_CHECKED_JOBS]]


def check_command_line(argv: Sequence[str]) -> list[TrialConf]:
    """Compose and validate every job a command line would run (a sweep's are then recorded
    for admitsim's sweeper: :func:`was_checked`).

    Raises
    ------
    ConfigError, UsageError
        With the one line to show the user.
    """
    overrides, multirun, runs = _split(argv)
    if not runs:
        return []
    global _checked_jobs
    _checked_jobs = frozenset()
    jobs = _jobs(overrides, multirun)
    dirs: list = []
    with contextlib.closing(compose_many(jobs, with_hydra=True, output_dirs=dirs)) as configs:
        checked = _check_jobs(configs, jobs, dirs, multirun)
    if multirun and not any(a.split("=")[0] in _SOURCE_FLAGS for a in argv):
        _checked_jobs = frozenset((str(CONF_DIR), "config", tuple(job)) for job in jobs)
    return checked


#: The jobs of the sweep the last :func:`check_command_line` of this process composed and
#: validated, each as ``(config folder, config name, overrides)``. Hydra's basic sweeper would
#: compose every job once more, serially, before it launches any; admitsim's sweeper
#: (hydra_plugins/admitsim_sweeper) asks :func:`was_checked` and skips these. Nothing is
#: recorded when a flag points Hydra at other configs (``--config-dir`` adds a folder the
#: check here does not search): Hydra checks those jobs itself.
_checked_jobs: frozenset[tuple[str, str, tuple[str, ...]]] = frozenset()


def was_checked(config_dir: str, config_name: str, overrides: Sequence[str]) -> bool:
    """:func:`check_command_line` composed and validated this job, with these overrides in
    this order, from this config folder and name, in this process."""
    return (str(config_dir), config_name, tuple(overrides)) in _checked_jobs


def _output_dir(cfg, key: str):
    """The resolved folder, or None where only Hydra's runtime can resolve it (``${hydra:...}``
    is set when a job starts). Any other interpolation that fails is the user's mistake."""
    from omegaconf import OmegaConf

    try:
        return OmegaConf.select(cfg, key)
    except Exception as err:  # noqa: BLE001 - OmegaConf's interpolation errors
        raw = OmegaConf.to_container(cfg, resolve=False)
        for part in key.split("."):
            raw = raw.get(part) if isinstance(raw, dict) else None
        if "${hydra:" in str(raw):
            return None
        raise ConfigError(key, raw, f"cannot be resolved ({str(err).splitlines()[0][:80]})") \
            from None


def _check_jobs(configs, jobs, dirs, multirun: bool) -> list[TrialConf]:
    checked: list[TrialConf] = []
    while True:
        try:
            cfg = next(configs)
        except StopIteration:
            break
        except ConfigError:
            raise
        except Exception as err:  # noqa: BLE001 - Hydra's and OmegaConf's many error types
            raise _with_given_value(_translate_hydra_error(err), jobs[len(checked)]) from None
        checked.append(validate(cfg))
        _check_backend_installed(checked[-1])
        if len(dirs) == 1:
            run_dir, sweep_dir = dirs[0]
            _check_output_dir("hydra.sweep.dir" if multirun else "hydra.run.dir",
                              sweep_dir if multirun else run_dir)
    return checked


def _check_backend_installed(tc: TrialConf) -> None:
    """A backend whose client library is an extra that is not installed: say which."""
    from admitsim.config import RtdeConf

    if isinstance(tc.backend, RtdeConf) and not _installed("rtde_control"):
        raise UsageError('backend=rtde needs ur_rtde: pip install -e ".[rtde]"')


def _check_output_dir(key: str, value) -> None:
    """The run folder can be made: not empty (Hydra would write into the current folder), and
    its nearest existing parent is a folder this user can create files in."""
    import os
    import tempfile
    from pathlib import Path

    if value is None:
        return  # an interpolation only Hydra's runtime resolves: Hydra checks it
    if not str(value).strip():
        raise ConfigError(key, value, "expected a folder for the run data, not empty")
    try:
        path = Path(str(value)).absolute()  # as Hydra takes it: no ~ expansion
        parent = path
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            raise ConfigError(key, str(value), f"expected a folder path, but {parent} is a file")
        tempfile.TemporaryDirectory(dir=parent).cleanup()
    except ConfigError:
        raise
    except (OSError, ValueError) as err:  # a name too long, no permission, a NUL byte
        why = getattr(err, "strerror", None) or str(err).splitlines()[0] or type(err).__name__
        raise ConfigError(key, str(value)[:120],
                          f"expected a folder that can be written ({why})") from None
    if not os.access(parent, os.W_OK):
        raise ConfigError(key, str(value), f"expected a folder that can be written ({parent})")


def is_multirun(argv: Sequence[str]) -> bool:
    """The command line asks for a sweep (``-m`` / ``--multirun``)."""
    return _split(argv)[1]


def exit_on_user_error(argv: Sequence[str]) -> None:
    """Run :func:`check_command_line`; on a mistake print one line and exit with code 2."""
    try:
        check_command_line(argv)
    except (ConfigError, UsageError) as err:
        print(f"admitsim: {err}", file=sys.stderr)
        raise SystemExit(2) from None
