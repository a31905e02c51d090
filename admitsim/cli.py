"""admitsim's command line: Hydra's app, checked through Hydra's own hooks.

A user's mistake is one line on stderr and exit code 2, and nothing is written. Where the
check happens:

* **one run**: :class:`CheckConfig`, a Hydra callback (``hydra.callbacks`` in
  ``conf/config.yaml``). Its ``on_run_start`` sees the composed config before Hydra makes the
  run folder, and validates it (:func:`admitsim.config.validate`) and the folder's path.
* **a sweep**: admitsim's sweeper (``hydra_plugins/admitsim_sweeper``) checks every job with
  :func:`check_sweep` before the basic sweeper makes the sweep folder or launches anything.
* **Hydra's own errors** (a malformed override, an unknown group option or key, a value of
  the wrong type) are raised by Hydra before any hook runs. :func:`main` asks Hydra for the
  exception itself (``HYDRA_FULL_ERROR``, unless the user set it) and prints one line made
  from the exception's fields (:func:`one_line`), not from its English text.
* ``--cfg`` prints a config without running anything, and Hydra has no hook there: that one
  command is composed and validated here first (:func:`_check_cfg_command`).

The help page is a Hydra help template (``conf/hydra/help/admitsim.yaml``) whose key table is
generated from the schema's declarations (:func:`key_table`).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from admitsim import CONF_DIR, __version__
from admitsim.config import ConfigError, TrialConf, register_configs, validate
from admitsim.recorder import folder_problem

__all__ = ["CheckConfig", "Refusal", "SweepCheck", "UsageError", "check_job", "check_sweep",
           "compose", "key_table", "one_line", "run_hydra_app"]

#: Launchers whose Hydra plugin comes with an extra of admitsim's: option prefix ->
#: (the plugin's module, the extra).
LAUNCHER_EXTRAS = {"ray": ("hydra_plugins.hydra_ray_launcher", "ray"),
                   "submitit": ("hydra_plugins.hydra_submitit_launcher", "slurm")}


class UsageError(ValueError):
    """A malformed command line. ``str(err)`` is the one line shown."""


class Refusal(BaseException):
    """Raised by a hook to refuse a command line. A BaseException, because Hydra turns an
    Exception raised in a callback into a warning and runs the job anyway; the entry point
    prints ``line`` and exits 2."""

    def __init__(self, line: str) -> None:
        super().__init__(line)
        self.line = line


# --------------------------------------------------------------------------------------------
# Composing, for scripts and tests
# --------------------------------------------------------------------------------------------


def compose(overrides: Sequence[str] = (), *, config_dir: str | Path | None = None,
            config_name: str = "config", with_hydra: bool = False) -> DictConfig:
    """Compose the shipped config tree with overrides, as a run would (no run folder).

    Parameters
    ----------
    overrides : sequence of str
        Hydra overrides (``k=300``, ``backend=rtde`` ...).
    config_dir : path, optional
        A folder of the user's own configs, searched before the shipped ones (the command
        line's ``--config-dir``).
    config_name : str
        The primary config.
    with_hydra : bool
        Keep the ``hydra`` node.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    register_configs()
    overrides = list(overrides)
    if config_dir is not None:
        overrides.append(f"hydra.searchpath=[file://{Path(config_dir).absolute()}]")
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=overrides,
                             return_hydra_config=with_hydra)


# --------------------------------------------------------------------------------------------
# The checks
# --------------------------------------------------------------------------------------------


def check_job(cfg: DictConfig, dir_key: str = "hydra.run.dir") -> TrialConf:
    """Validate a composed job (with its ``hydra`` node) and the folder it would write to.

    Raises
    ------
    ConfigError
        With the one line to show the user.
    """
    if "hydra" in cfg:
        check_output_dir(dir_key, _output_dir(cfg, dir_key),
                         overwrite=cfg.get("overwrite") is True)
    return validate(cfg)


def stability_verdict(tc: TrialConf) -> str | None:
    """The loop's predicted stability as ``stability_check`` asks (:mod:`admitsim.stability`):
    None when it is off or the loop is predicted stable, else the one line to warn with.

    Raises
    ------
    ConfigError
        With ``stability_check=refuse``, for a loop predicted unstable.
    """
    if tc.stability_check == "off":
        return None
    from admitsim.stability import predict

    try:
        p = predict(tc)
    except (ArithmeticError, ValueError, KeyError) as err:  # numpy's LinAlgError included
        # The model cannot say (extreme numbers: b=1e308, a mode without a model): not a
        # verdict of stable. refuse stays refuse; warn says so and runs.
        why = f"the loop's stability could not be predicted ({type(err).__name__}: " \
              f"{str(err).splitlines()[0][:120] if str(err) else 'no message'})"
        if tc.stability_check == "refuse":
            raise ConfigError("stability_check", "refuse",
                              f"{why}; stability_check=warn runs it anyway") from None
        return f"admitsim: warning: {why} (stability_check=off silences this)"
    if p.stable:
        return None
    if tc.stability_check == "refuse":
        raise ConfigError("stability_check", "refuse",
                          f"{p.summary}; stability_check=warn runs it anyway")
    return f"admitsim: warning: {p.summary} (stability_check=off silences this)"


class CheckConfig(Callback):
    """Hydra callback: validate a single run's config before Hydra makes its run folder, and
    predict its loop's stability (``stability_check``)."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            warning = stability_verdict(check_job(config, "hydra.run.dir"))
        except ConfigError as err:
            raise Refusal(f"admitsim: {err}") from None
        if warning:
            print(warning, file=sys.stderr, flush=True)


@dataclass
class SweepCheck:
    """What :func:`check_sweep` found: every job's validated config, in order, and the
    number of compositions it took."""

    jobs: list[TrialConf]
    compositions: int


def check_sweep(master: DictConfig, jobs: Sequence[Sequence[str]], load) -> SweepCheck:
    """Validate every job of a sweep, composing once per distinct set of group choices.

    A sweep's jobs differ mostly in values (``k=300,1000``), rarely in config groups
    (``backend=...``). Composing each job (what Hydra's basic sweeper does before it launches,
    about 70 ms a job) made a 1,000-job sweep wait over a minute before its first trial. Here
    the jobs are grouped by the overrides only a composition can apply (group choices, ``+`` and
    ``~`` edits, dicts); each group is composed once with Hydra's loader. A plain value of a
    key that an interpolation of that composition reads (``exp``, which ``k`` follows) is then
    set on a copy of it, unresolved, as Hydra sets a value override after composing
    (``OmegaConf.update`` on the struct-mode config), and the result validated, once per
    distinct set of such values (5 ms against a composition's 60). Hydra applies a job's
    config overrides in their order, so a value that one of the job's composed edits also
    touches (``exp=1 ++exp=3``, ``k=100 ++k=500``) is composed with them in the job's order
    instead. A job's other
    overrides (``key=value`` on a declared scalar or list field) are then applied to a copy of
    the dataclasses they change (the rest is shared with the group's validated config), each
    value converted by OmegaConf exactly as in a composition (a structured node of the field's
    dataclass); each changed field is checked against its declaration
    (:func:`admitsim.params.check_key`) and then every cross-field rule (``TrialConf.check``):
    all that :func:`admitsim.config.validate` checks that the job's values can fail.

    Parameters
    ----------
    master : DictConfig
        The sweep's composed config (with ``hydra``).
    jobs : sequence of sequence of str
        Each job's overrides, as the sweeper will launch them.
    load : callable
        ``load(overrides) -> DictConfig``: Hydra's composition of one job.

    Returns
    -------
    SweepCheck

    Raises
    ------
    ConfigError
        For the first bad job, with the one line to show the user.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from admitsim.params import check_key

    subdir = OmegaConf.to_container(master.hydra.sweep, resolve=False).get("subdir")
    check_output_dir("hydra.sweep.dir", _output_dir(master, "hydra.sweep.dir"),
                     overwrite=master.get("overwrite") is True, n_jobs=len(jobs),
                     subdir=None if subdir == _HYDRA_SUBDIR else str(subdir))
    launcher = str(master.hydra.launcher.get("_target_", "")).rsplit(".", 1)[-1]
    if launcher in _JOBLIB_LAUNCHERS:
        from hydra_plugins.admitsim_launcher.launcher import check_options

        check_options(master.hydra.launcher)
    choices = set(OmegaConf.to_container(master.hydra.runtime.choices).keys())
    parser = OverridesParser.create()
    # A sweep's jobs share most of their override strings (all but the swept one, often):
    # each distinct string is parsed once.
    parsed_lines: dict[str, Any] = {}
    plain: dict[str, bool] = {}  # line -> a plain key=value (see _is_plain_value)

    def parse(line: str):
        p = parsed_lines.get(line)
        if p is None:
            p = parsed_lines[line] = parser.parse_override(line)
            plain[line] = _is_plain_value(p, choices)
        return p

    compositions = 0

    def compose(overrides: Sequence[str]) -> DictConfig:
        nonlocal compositions
        compositions += 1
        return load(list(overrides))

    # The group lines' composition, and the names its interpolations read (a preset may add
    # some), once per distinct set of group lines.
    loaded: dict[tuple[str, ...], tuple[DictConfig, set[str]]] = {}
    composed: dict[tuple[str, ...], TrialConf | None] = {}
    checked: list[TrialConf] = []
    for job in jobs:
        parsed = [parse(line) for line in job]
        groups = tuple(line for line in job if not plain[line])
        if groups not in loaded:
            try:
                cfg = compose(groups)
            except Exception:  # noqa: BLE001 - the job's own composition says what is wrong
                loaded[groups] = (None, set())
            else:
                loaded[groups] = (cfg, _interpolated_keys(cfg))
        cfg, referenced = loaded[groups]
        # The job's lines that need a composition, in its order: the group lines and the
        # values an interpolation reads; its other values go onto the validated config.
        ordered = tuple(line for line, p in zip(job, parsed)
                        if not plain[line] or _top(p) in referenced)
        fast = [p for line, p in zip(job, parsed) if line not in ordered]
        # Hydra applies a job's config overrides in the order given; a value is applied apart
        # from them only where none of them touches its key.
        edited = [p.key_or_group for line, p in zip(job, parsed)
                  if not plain[line] and p.key_or_group not in choices]
        # An edit that fails on its own may not fail after the job's earlier lines (or fails
        # with another message): such a job is composed whole, in its order, as Hydra does.
        whole = cfg is None or any(_overlap(p.key_or_group, key) for p in fast for key in edited)
        if not whole and ordered not in composed:
            refs = [p for line, p in zip(job, parsed) if plain[line] and line in ordered]
            if refs:
                in_order = any(_overlap(p.key_or_group, key) for p in refs for key in edited)
                cfg = None if in_order else _with_values(cfg, refs)
                if cfg is None:
                    cfg = compose(ordered)
            try:
                composed[ordered] = validate(cfg)
            except ConfigError:
                # The group choices alone make no valid trial: a key they leave required is
                # one of the job's values (backend=rtde backend.host=...). Such jobs are
                # composed whole, each, and their own error is the one shown.
                composed[ordered] = None
        base = None if whole else composed[ordered]
        keys = [p.key_or_group for p in fast]
        try:
            if base is None:
                tc = validate(compose(list(job)))
            else:
                # The base passed every check; the job differs from it in `keys` alone. Copy
                # what those keys change (the dataclasses on their paths, not the tree), check
                # each changed field against its declaration and every cross-field rule: the
                # checks a full validate() makes that the job's values can fail.
                tc = _copy_paths(base, keys)
                for p in fast:
                    _assign(tc, p.key_or_group, p.value())
                for key in keys:
                    check_key(tc, key)
                tc.check()
            checked.append(tc)
            if tc.stability_check == "refuse":
                # Refusing must happen before anything runs; a warning is each job's own
                # (admitsim.commands.run), so that a large sweep does not wait for them.
                stability_verdict(tc)
        except ConfigError as err:
            raise _in_job(err, job) from None
    _check_one_job_per_robot(master, checked)
    _check_one_log_per_job(checked)
    return SweepCheck(jobs=checked, compositions=compositions)


#: The launchers that run a sweep's jobs on joblib's processes, ``hydra.launcher.n_jobs`` at a
#: time: Hydra's and admitsim's (hydra_plugins/admitsim_launcher), by class name.
_JOBLIB_LAUNCHERS = ("JoblibLauncher", "AdmitsimLauncher")


def _check_one_job_per_robot(master: DictConfig, jobs: Sequence[TrialConf]) -> None:
    """Two jobs of a sweep on one real robot (``backend=rtde``, the same robot, not dry runs,
    which upload nothing) must not run at once: each uploads its control script and drives
    the arm, so two would take the controller from each other mid-motion. A launcher that may
    run jobs side by side (joblib with ``n_jobs`` other than 1, Ray, Slurm) is refused for
    such a sweep. One robot under two names (``192.168.1.10`` and a host name that resolves to
    it, ``::ffff:192.168.1.10``) is one robot: :func:`_robot_addresses`."""
    hosts = [getattr(tc.backend, "host", None) for tc in jobs
             if tc.backend.name == "rtde" and not getattr(tc.backend, "dry_run", False)]
    if len(hosts) < 2:
        return
    launcher = master.hydra.launcher
    target = str(launcher.get("_target_", ""))
    joblib = target.rsplit(".", 1)[-1] in _JOBLIB_LAUNCHERS
    if target.endswith("BasicLauncher") or (joblib and launcher.get("n_jobs") == 1):
        return  # one job at a time
    addresses: dict[str, frozenset] = {}  # each name resolved once
    keys = [addresses.setdefault(h, _robot_addresses(h)) for h in hosts]
    seen: dict[str, int] = {}  # address -> the first job on it
    pair = None
    for j, key in enumerate(keys):
        i = next((seen[a] for a in key if a in seen), None)
        if i is not None:
            pair = (i, j)
            break
        seen.update((a, j) for a in key)
    if pair is None:
        return
    i, j = pair
    names = hosts[i] if hosts[i] == hosts[j] else f"{hosts[i]} (also named {hosts[j]})"
    n = sum(1 for k in keys if k & keys[i])
    if joblib:
        raise ConfigError("hydra.launcher.n_jobs", launcher.get("n_jobs"),
                          f"expected 1: {n} jobs drive the robot at {names} "
                          "(backend=rtde), one at a time")
    raise ConfigError("hydra/launcher", target.rsplit(".", 1)[-1],
                      f"{n} jobs drive the robot at {names} (backend=rtde): "
                      "run them one at a time (the joblib launcher with hydra.launcher.n_jobs=1)")


def _check_one_log_per_job(jobs: Sequence[TrialConf]) -> None:
    """A dry run's command log given by path (``backend.dry_run_log``) that several jobs of
    a sweep share: the second job would refuse the file the first made (or, side by side,
    both write it at once). Each job's default is its own run folder's."""
    logs = [getattr(tc.backend, "dry_run_log", None) for tc in jobs]
    named = [os.path.abspath(str(p)) for p in logs if p]  # a.jsonl and ./a.jsonl: one file
    shared = next((p for i, p in enumerate(named) if p in named[:i]), None)
    if shared is not None:
        raise ConfigError("backend.dry_run_log", shared,
                          f"expected one file per job: {named.count(shared)} jobs of this sweep "
                          "would write it; leave the key out (each run folder gets its own "
                          "dry_run_commands.jsonl)")


def _robot_addresses(host) -> frozenset:
    """:func:`admitsim.backends.rtde_backend.robot_addresses` (the backend's lock on a robot
    follows the same rule)."""
    from admitsim.backends.rtde_backend import robot_addresses

    return robot_addresses(host)


def _copy_paths(tc: TrialConf, keys: Sequence[str]) -> TrialConf:
    """A copy of ``tc`` that shares every part but the dataclasses on the paths of ``keys``
    (``backend.speed_cap`` copies the TrialConf and its backend): setting those keys on the
    copy leaves ``tc`` as it was. A key that names no field is left for :func:`_assign` to
    report."""
    import copy
    from dataclasses import is_dataclass

    out = copy.copy(tc)
    done: set[str] = set()
    for key in keys:
        obj, path = out, ""
        for part in key.split(".")[:-1]:
            child = getattr(obj, part, None)
            if not is_dataclass(child):
                break
            path += part + "."
            if path not in done:
                child = copy.copy(child)
                setattr(obj, part, child)
                done.add(path)
            obj = child
    return out


def _in_job(err: ConfigError, job: Sequence[str]) -> ConfigError:
    """The error of one job of a sweep: the same line as for a single run (it names the key
    and the value, which identify the job)."""
    return err


def _interpolated_keys(cfg: DictConfig) -> set[str]:
    """The top-level names that an interpolation of the trial's config reads
    (``${oc.select:'experiments.${exp}.k'}`` reads ``experiments`` and ``exp``)."""
    import re

    raw = OmegaConf.to_container(cfg, resolve=False)
    raw.pop("hydra", None)
    names: set[str] = set()

    def walk(x):
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
        elif isinstance(x, str) and "${" in x:
            names.update(m.split(".")[0] for m in re.findall(r"[\$'{]\{?([A-Za-z_][\w.]*)", x))

    walk(raw)
    return names


def _is_plain_value(p, choices: set[str]) -> bool:
    """A plain ``key=value`` change of a field, which :func:`check_sweep` applies without a
    composition; anything else (a group choice, ``+``/``~`` edits, a dict) is composed."""
    key = p.key_or_group
    return (not p.is_hydra_override() and p.package is None and not p.is_add()
            and not p.is_force_add() and not p.is_delete() and key not in choices
            and not isinstance(p.value(), dict)
            and all(part.isidentifier() for part in key.split(".")))


def _top(p) -> str:
    """The top-level name an override's key starts with."""
    return p.key_or_group.split(".")[0]


def _overlap(a: str, b: str) -> bool:
    """Two dotted keys name the same node, or one lies inside the other."""
    return a == b or a.startswith(b + ".") or b.startswith(a + ".")


def _with_values(cfg: DictConfig, values) -> DictConfig | None:
    """A copy of a composed (unresolved) config with plain value overrides set as Hydra sets
    them after its composition (``OmegaConf.update`` on the struct-mode config, in order);
    None where one cannot be set (Hydra's own composition then gives its error)."""
    out = copy.deepcopy(cfg)
    try:
        for p in values:
            OmegaConf.update(out, p.key_or_group, p.value(), merge=True)
    except Exception:  # noqa: BLE001 - whatever it is, the composition reports it
        return None
    return out


@functools.lru_cache(maxsize=None)
def _typed_node(cls: type) -> DictConfig:
    """A structured config of one dataclass: assigning to it converts and type-checks a value
    as a composition does."""
    return OmegaConf.structured(cls)


def _assign(tc: TrialConf, key: str, value: Any) -> None:
    """Set ``key`` (dotted) of a validated config to an override's value, converted by
    OmegaConf as a composition converts it."""
    from dataclasses import fields as dc_fields
    from dataclasses import is_dataclass

    from omegaconf.errors import OmegaConfBaseException

    from admitsim.config import _omegaconf_error

    parts = key.split(".")
    obj: Any = tc
    for i, part in enumerate(parts):
        names = [f.name for f in dc_fields(obj)] if is_dataclass(obj) else []
        if part not in names:
            raise ConfigError(key, value,
                              f"unknown key{_did_you_mean(key)}; --help lists every key")
        if i < len(parts) - 1:
            obj = getattr(obj, part)
    node = _typed_node(type(obj))
    try:
        node[parts[-1]] = value
        converted = node[parts[-1]]
    except OmegaConfBaseException as err:
        e = _omegaconf_error(err)
        raise ConfigError(key, value, e.allowed) from None
    if OmegaConf.is_config(converted):
        converted = OmegaConf.to_container(converted)
    setattr(obj, parts[-1], converted)


def _output_dir(cfg: DictConfig, key: str):
    """The resolved folder, or None where only Hydra's runtime can resolve it (``${hydra:...}``
    is set when a job starts). Any other interpolation that fails is the user's mistake."""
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


#: Hydra's own ``hydra.sweep.subdir``: a sweep's job folders are its job numbers.
_HYDRA_SUBDIR = "${hydra.job.num}"


def check_output_dir(key: str, value, *, overwrite: bool = False,
                     n_jobs: int | None = None, subdir: str | None = None) -> None:
    """The run folder can be made: not empty (Hydra would write into the current folder), its
    nearest existing parent is a folder this user can create files in, and it holds no run
    unless ``overwrite`` (a sweep's folder then holds no job folder past its ``n_jobs``).
    ``subdir``: a sweep's ``hydra.sweep.subdir`` when it is not Hydra's default (job folders
    named otherwise than by number)."""
    if value is None:
        return  # an interpolation only Hydra's runtime resolves: Hydra checks it
    if not str(value).strip():
        raise ConfigError(key, value, "expected a folder for the run data, not empty")
    why = folder_problem(value)  # as Hydra takes it: no ~ expansion
    if why is not None:
        raise ConfigError(key, str(value)[:120], f"expected a folder that can be written ({why})")
    path = Path(str(value)).absolute()
    if path.is_dir():
        _check_no_run_in(key, str(value), path, overwrite, n_jobs, subdir)


def _check_no_run_in(key: str, value: str, path: Path, overwrite: bool,
                     n_jobs: int | None, subdir: str | None = None) -> None:
    """A run folder that holds a run, or a sweep folder that holds a sweep's jobs, is not
    written into: the new trial would replace the old one's files (and a killed run's chunks
    would be joined into the new time series). The default folders are new for each run.
    With ``overwrite`` each job replaces its own folder's run; a sweep's folder must then hold
    no job this sweep would not write (it would stay, and be read with the new ones)."""
    from admitsim.recorder import run_data_in

    if overwrite:
        if key != "hydra.sweep.dir" or n_jobs is None:
            return
        if subdir is not None:
            # Job folders named by, say, their overrides: which of the folder's runs this
            # sweep replaces, and which would stay beside its own, cannot be told here.
            found = next((d for d, _, _ in os.walk(path) if run_data_in(Path(d))), None)
            if found is not None:
                raise ConfigError("hydra.sweep.subdir", subdir,
                                  f"expected Hydra's default {_HYDRA_SUBDIR} with "
                                  f"overwrite=true on a folder that holds runs ({found}): "
                                  "an earlier sweep's runs that this one does not replace "
                                  "would stay and be read with it; choose a new "
                                  "hydra.sweep.dir")
            return
        stale = sorted(int(c.name) for c in path.iterdir() if c.is_dir() and c.name.isdigit()
                        and int(c.name) >= n_jobs and run_data_in(c) is not None)
        if stale:
            raise ConfigError(key, value, f"expected the runs of this sweep's {n_jobs} jobs "
                              f"only: job {stale[0]} of an earlier sweep would stay beside "
                              "them and be read with them; remove it or choose a new folder")
        return
    found = run_data_in(path)
    if found is None and key == "hydra.sweep.dir":
        found = "multirun.yaml" if (path / "multirun.yaml").exists() else next(
            (f"{child.name}/{run_data_in(child)}" for child in sorted(path.iterdir())
             if child.is_dir() and run_data_in(child) is not None), None)
    if found is not None:
        what = "a sweep" if key == "hydra.sweep.dir" else "a run"
        raise ConfigError(key, value, f"expected a new folder: it holds {what} already "
                          f"({found}), which this one would overwrite; choose another, leave "
                          "the key out (each run gets a new one), or give overwrite=true")


# --------------------------------------------------------------------------------------------
# Hydra's errors in one line
# --------------------------------------------------------------------------------------------


def one_line(err: BaseException, argv: Sequence[str] = ()) -> str | None:
    """The one line that says what is wrong with the user's input, or None when ``err`` is
    not a user's mistake (then it is shown as it is).

    Made from the exceptions' fields (the override, the missing option and the options there
    are, the key and value OmegaConf names), not from their English messages; the one
    exception is the config file a composition error names (``In 'scenario/offcentre':``),
    which no field carries. ``argv``
    supplies the value the user typed where the exception does not carry it.
    """
    from hydra.errors import (
        ConfigCompositionException,
        MissingConfigException,
        OverrideParseException,
        SearchPathException,
    )
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(err, (ConfigError, UsageError)):
        return f"admitsim: {err}"
    bad_file = _config_file_error(err)
    if bad_file is not None:
        return f"admitsim: {bad_file}"
    if isinstance(err, OverrideParseException):
        return f"admitsim: invalid override {err.override!r}: expected key=value " \
               "(a sweep a,b,c needs -m)"
    if isinstance(err, MissingConfigException):
        return f"admitsim: {_missing_option(err)}"
    if isinstance(err, SearchPathException):
        return f"admitsim: {str(err).splitlines()[0]}"
    # Hydra raises some composition errors from inside an ``except`` without ``from``: the
    # OmegaConf error is then the context, not the cause (a preset's key that the chosen
    # backend's schema lacks: +scenario=offcentre with backend=rtde).
    cause = err.__cause__ or err.__context__
    if isinstance(err, ConfigCompositionException) and isinstance(cause, OmegaConfBaseException):
        where = _config_named_in(err)
        from omegaconf.errors import ConfigAttributeError, ConfigKeyError

        key = getattr(cause, "full_key", None)
        if where and key and isinstance(cause, (ConfigAttributeError, ConfigKeyError)):
            # The key is the preset's, not the user's: say which file sets it.
            group = where.split("/")[0]
            if key == group or key.startswith(group + "."):
                # Its keys landed under its group's name: Hydra's default package.
                return (f"admitsim: invalid config: {where} sets {key}: a preset's first "
                        "line must be '# @package _global_' (its keys are then the trial's, "
                        "as the shipped presets' are)")
            why = " (a preset for another backend?)" if key.startswith("backend.") else ""
            return (f"admitsim: invalid config: {where} sets {key}, a key this config does "
                    f"not have{why}; --help lists every key")
        return f"admitsim: {_omegaconf_line(cause, argv)}"
    if isinstance(err, OmegaConfBaseException):
        return f"admitsim: {_omegaconf_line(err, argv)}"
    if isinstance(err, ConfigCompositionException) and "-m" not in argv \
            and "--multirun" not in argv:
        sweep = _first_sweep(argv)
        if sweep is not None:
            return f"admitsim: override {sweep!r} is a sweep: add -m (--multirun)"
    if isinstance(err, (ValueError, TypeError)) and _raised_in_hydra(err):
        # Hydra's defaults list checks a group option's type with a plain ValueError
        # (backend=-1e9): name the override that gave a group a non-name.
        bad = next((a for a in argv if a.lstrip("+~").split("=")[0] in _config_groups()
                    and "=" in a), None)
        what = f" {bad!r}" if bad else ""
        return f"admitsim: invalid override{what}: a config group's option is a name " \
               f"({str(err).strip().splitlines()[0][:80]})"
    if isinstance(err, ConfigCompositionException):
        unlisted = _unlisted_group(argv)
        if unlisted is not None and repr(unlisted.split("=")[0]) in str(err):
            return (f"admitsim: invalid override {unlisted!r}: the group "
                    f"{unlisted.split('=')[0]} is not in the defaults list: add it with "
                    f"+{unlisted}")
        # Hydra's own composition rules (a `+` on an existing key, a group option that is no
        # group): their text is the only field these exceptions have; keep its first line.
        return f"admitsim: invalid config: {str(err).strip().splitlines()[0]}"
    return None


@functools.lru_cache(maxsize=1)
def _default_groups() -> frozenset[str]:
    """The config groups conf/config.yaml's defaults list chooses from (``backend``,
    ``disturbance``); an option of any other group is added with ``+group=name``."""
    defaults = OmegaConf.load(CONF_DIR / "config.yaml").get("defaults", [])
    return frozenset(k for d in defaults if isinstance(d, (dict, DictConfig))
                     for k in d if not str(k).startswith("override"))


def _unlisted_group(argv: Sequence[str]) -> str | None:
    """The first override that sets an option of a config group the defaults list does not
    hold without the ``+`` that adds it (``preset=mine`` for ``+preset=mine``), or None."""
    groups = _config_groups()
    for a in argv:
        if a.startswith(("+", "~", "-")) or "=" not in a:
            continue
        key = a.split("=", 1)[0]
        if key in groups and key not in _default_groups() and not key.startswith("hydra"):
            return a
    return None


def _config_file_error(err: BaseException) -> str | None:
    """A config file that is not YAML (a bracket left open, a Python tag, bytes that are not
    UTF-8), wherever it sits in ``err``'s chain: one line naming the file, the line and the
    problem; None for any other error."""
    import yaml

    seen = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, yaml.MarkedYAMLError):
            mark = e.problem_mark or e.context_mark
            where = f"{mark.name}, line {mark.line + 1}" if mark is not None else "a config file"
            what = " ".join(str(p) for p in (e.context, e.problem) if p)
            return f"invalid config file {where}: {what or type(e).__name__}"
        if isinstance(e, yaml.YAMLError):
            return f"invalid config file: {str(e).splitlines()[0]}"
        if isinstance(e, UnicodeDecodeError):
            return (f"invalid config file: not UTF-8 text ({e.reason} at byte {e.start}): "
                    "save it as UTF-8")
        e = e.__cause__ or e.__context__
    return None


def _config_named_in(err: BaseException) -> str | None:
    """The config file a composition error names (``In 'scenario/offcentre': ...``), the one
    field of Hydra's message that says which file set the bad key."""
    import re

    m = re.match(r"In '([^']+)':", str(err))
    return m.group(1) if m else None


def _raised_in_hydra(err: BaseException) -> bool:
    """The exception was raised inside Hydra's own code (not by a task or a plugin)."""
    tb = err.__traceback__
    last = None
    while tb is not None:
        last = tb
        tb = tb.tb_next
    module = last.tb_frame.f_globals.get("__name__", "") if last is not None else ""
    return module.startswith("hydra.")


def _config_groups() -> set[str]:
    """The config groups a command line can choose from: the shipped tree's folders and the
    ConfigStore's groups (``backend``, ``hydra/launcher`` ...)."""
    from hydra.core.config_store import ConfigStore

    groups = {str(p.relative_to(CONF_DIR)) for p in CONF_DIR.rglob("*") if p.is_dir()}

    def walk(node: dict, prefix: str) -> None:
        for name, child in node.items():
            if isinstance(child, dict):
                groups.add(prefix + name)
                walk(child, prefix + name + "/")

    walk(ConfigStore.instance().repo, "")
    return groups


def _installed(module: str) -> bool:
    """The module can be imported (without importing it)."""
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _first_sweep(argv: Sequence[str]) -> str | None:
    """The first override of ``argv`` that Hydra's parser reads as a sweep (a,b / range)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for a in argv:
        if a.startswith("-") or "=" not in a:
            continue
        try:
            if parser.parse_override(a).is_sweep_override():
                return a
        except Exception:  # noqa: BLE001 - not an override Hydra can parse
            continue
    return None


def _missing_option(err) -> str:
    missing = err.missing_cfg_file or "?"
    group, _, option = missing.rpartition("/")
    plugin = LAUNCHER_EXTRAS.get(option.split("_")[0]) if group == "hydra/launcher" else None
    if plugin is not None and not _installed(plugin[0]):
        return (f"hydra/launcher={option} needs its Hydra plugin: "
                f'pip install -e ".[{plugin[1]}]"')
    options = ", ".join(err.options) if err.options else "none"
    if not group:
        return f"config {option!r} not found"
    return f"invalid config: {group}={option!r} (expected one of {options})"


def _given(key: str, argv: Sequence[str]):
    """The value the command line gave ``key`` (the text after ``=``), or None."""
    for a in argv:
        k, sep, v = a.lstrip("+~").partition("=")
        if sep and k == key:
            return v
    return None


def _omegaconf_line(err, argv: Sequence[str] = ()) -> str:
    key = getattr(err, "full_key", None) or "config"
    value = getattr(err, "value", None)
    if value is None:
        value = _given(key, argv)
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    from admitsim.config import expected_for

    expected = expected_for(err)
    if isinstance(err, (ConfigAttributeError, ConfigKeyError)):
        if "." not in key and key not in _every_key():
            # A key inside a list of tables (a push of disturbance.pushes): OmegaConf names it
            # alone; the override that gave it says where it is.
            where = next((a.lstrip("+~").partition("=")[0] for a in argv
                          if "=" in a and re.search(rf"[{{,\s]{re.escape(key)}\s*:", a)), None)
            if where:
                key = f"{where}[].{key}"
        return str(ConfigError(key, value if value is not None else "?",
                               f"unknown key{_did_you_mean(key)}; --help lists every key"))
    return str(ConfigError(key, value, expected))


@functools.lru_cache(maxsize=1)
def _every_key() -> tuple[str, ...]:
    """Every key of the trial's schema, every backend's included (as ``--help`` lists them)."""
    from admitsim.backends import backend_schemas
    from admitsim.params import describe_params

    keys = {d.key for d in describe_params(TrialConf)}
    for schema in backend_schemas().values():
        keys |= {d.key for d in describe_params(schema, "backend.")}
    # The entries of disturbance.pushes are pushes: their keys are push's.
    keys |= {f"disturbance.pushes[].{k.split('.', 1)[1]}" for k in list(keys)
             if k.startswith("push.")}
    # The nested tables' own names (push, disturbance.pushes' entries): a key's parent.
    keys |= {k.rsplit(".", 1)[0] for k in list(keys) if "." in k}
    return tuple(sorted(keys))


def _did_you_mean(key: str) -> str:
    """``"; did you mean payload.mass?"`` for ``payload.mas``: the closest key of the same
    parent (or any, for a top-level one), or ""."""
    import difflib

    parent, _, leaf = key.rpartition(".")
    same = [k for k in _every_key() if k.rpartition(".")[0] == parent]
    close = difflib.get_close_matches(leaf, [k.rpartition(".")[2] for k in same], n=1)
    if close:
        return f"; did you mean {parent + '.' if parent else ''}{close[0]}?"
    close = difflib.get_close_matches(key, _every_key(), n=1)
    return f"; did you mean {close[0]}?" if close else ""


# --------------------------------------------------------------------------------------------
# Help
# --------------------------------------------------------------------------------------------


def key_table(markdown: bool = False) -> str:
    """Every key of a trial with its type, default, unit, bounds and meaning, from the
    declarations (the help page and the README's table are this)."""
    from admitsim.backends import backend_schemas
    from admitsim.params import describe_params

    rows: list[tuple[str, ...]] = []
    for d in describe_params(TrialConf):
        if d.key.startswith("backend."):
            continue
        rows.append((d.key, d.type, _fmt_default(d.default), d.unit, d.bounds, d.help))
    shared = {d.key for d in describe_params(TrialConf) if d.key.startswith("backend.")}
    for name, schema in backend_schemas().items():
        for d in describe_params(schema, "backend."):
            label = d.key if d.key in shared else f"{d.key} ({name})"
            if d.key in shared and name != next(iter(backend_schemas())):
                continue
            rows.append((label, d.type, _fmt_default(d.default), d.unit, d.bounds, d.help))
    if markdown:
        out = ["| key | type | default | unit | bounds | meaning |",
               "|---|---|---|---|---|---|"]
        out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
        return "\n".join(out)
    width = max(len(r[0]) for r in rows)
    lines = []
    for key, typ, default, unit, bounds, help_ in rows:
        facts = ", ".join(x for x in (f"default {default}", unit and f"unit {unit}", bounds)
                          if x)
        lines.append(f"  {key:<{width}}  {help_}" + (f" [{facts}]" if facts else ""))
    return "\n".join(lines)


def _fmt_default(v: Any) -> str:
    text = "null" if v is None else str(v).lower() if isinstance(v, bool) else str(v)
    if text.startswith("${"):
        return "from exp"  # an interpolation: the preset exp picks
    if len(text) > 40:
        text = text[:37] + "..."
    return text


def run_dir_label(_root_: DictConfig) -> str:
    """The part of a run folder's name that says what it ran (``exp3``, or ``k1000_comp-off``
    for a run that is no paper experiment): :func:`admitsim.summary.run_label` of the
    validated config, made safe for a file name. A config that does not validate gets
    ``invalid`` (the check refuses it before any folder is made)."""
    import re

    from admitsim.summary import run_label

    try:
        label = run_label(validate(_root_))
    except Exception:  # noqa: BLE001 - refused by the check anyway
        return "invalid"
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", label).strip("_") or "run"


def _register_resolvers() -> None:
    # The help template is a string.Template: a literal $ is written $$.
    OmegaConf.register_new_resolver("admitsim_keys", lambda: key_table().replace("$", "$$"),
                                    replace=True)
    OmegaConf.register_new_resolver("admitsim_version", lambda: __version__, replace=True)
    OmegaConf.register_new_resolver("admitsim_label", run_dir_label, replace=True)


# --------------------------------------------------------------------------------------------
# The entry point
# --------------------------------------------------------------------------------------------


def _check_cfg_command(argv: Sequence[str]) -> None:
    """``--cfg`` prints a config and runs nothing: Hydra calls no hook there, so the command is
    composed and validated here before Hydra prints it."""
    from hydra._internal.utils import get_args_parser

    args = get_args_parser().parse_args(list(argv))
    if not args.cfg or args.help or args.hydra_help or args.config_path:
        return  # --config-path replaces the primary config folder: Hydra alone knows it
    config_dir = args.config_dir
    cfg = compose(args.overrides, config_dir=config_dir,
                  config_name=args.config_name or "config", with_hydra=True)
    if args.cfg in ("job", "all"):
        validate(cfg)


def _register_plugins() -> None:
    """Hydra instantiates only the plugins it found by listing the ``hydra_plugins`` folders
    on ``sys.path``. An editable install's sweeper and launcher (``pip install -e .``) are no
    folder there: setuptools' finder maps the modules, which an import reaches and the listing
    does not. So they are registered by hand, with Hydra's ``Plugins.register`` (a second time
    is a no-op).

    Hydra's scan executes every plugin module it finds anew, its own ``BasicSweeper`` among
    them: a sweeper imported before the scan extends the class the scan replaced, and
    Hydra's ``__init__`` then refuses it. Such a module is imported again after the scan."""
    import importlib

    from hydra._internal.core_plugins import basic_sweeper
    from hydra.core.plugins import Plugins

    plugins = Plugins.instance()  # the scan, once per process
    import hydra_plugins.admitsim_sweeper.sweeper as module
    from hydra_plugins.admitsim_launcher import launcher

    if not issubclass(module.AdmitsimSweeper, basic_sweeper.BasicSweeper):
        module = importlib.reload(module)
    plugins.register(module.AdmitsimSweeper)
    plugins.register(launcher.AdmitsimLauncher)


def run_hydra_app(app, argv: Sequence[str] | None = None) -> None:
    """Run a ``@hydra.main`` app on ``argv``; a user's mistake exits 2 with one line."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # Hydra's parser takes its flags before the overrides only: "exp=3 -m k=300,1000" was an
    # argparse usage block. -m (--multirun) takes no value, so it can go first.
    for flag_ in ("-m", "--multirun"):
        if flag_ in argv and argv.index(flag_) > 0:
            argv.remove(flag_)
            argv.insert(0, flag_)
    if argv == ["--version"]:
        import hydra

        print(f"admitsim {__version__} (Hydra {hydra.__version__})")
        raise SystemExit(0)
    user_wants_traceback = bool(os.environ.get("HYDRA_FULL_ERROR"))
    # Hydra prints its errors itself unless this is set; then it raises them to us, and the
    # user's mistakes among them are shown in one line.
    os.environ["HYDRA_FULL_ERROR"] = "1"
    old_argv = sys.argv
    sys.argv = [old_argv[0], *argv]
    try:
        # Inside the try: a Ctrl-C while the schema loads (a fifth of a second) is one line.
        _register_resolvers()
        register_configs()
        _register_plugins()
        _check_cfg_command(argv)
        app()
    except Refusal as r:
        print(r.line, file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        # A trial catches its own (it ends "interrupted", its folder written): this is
        # Ctrl-C before a single run's trial started, or a sweep's launcher stopped.
        print("admitsim: interrupted (a trial that had started kept its run folder)",
              file=sys.stderr)
        raise SystemExit(130) from None
    except Exception as err:  # noqa: BLE001 - sorted into mistakes and failures below
        line = None if user_wants_traceback else one_line(err, argv)
        if line is None:
            raise
        print(line, file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        sys.argv = old_argv
        if not user_wants_traceback:
            os.environ.pop("HYDRA_FULL_ERROR", None)


with contextlib.suppress(ValueError):
    _register_resolvers()
