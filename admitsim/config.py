"""The trial's configuration: one schema of typed dataclasses, and its validation.

Each parameter is declared once, with its unit, bounds and help, by
:func:`admitsim.params.param` in the dataclass that owns it: the core owns its own
(:class:`~admitsim.core.sequencer.TaskConf`, :class:`~admitsim.core.estimator.EstimatorConf`),
each backend module its schema (registered in :data:`admitsim.backends.BACKENDS`), the fault
wrapper :class:`~admitsim.backends.faults.FaultsConf`. :class:`TrialConf` gathers them.

Hydra composes ``conf/`` on top of these dataclasses (registered in the ``ConfigStore`` by
:func:`register_configs`; the ``backend`` group's options are the registered backends, with no
YAML file of their own). OmegaConf checks types as it composes. :func:`validate` turns the
composed config into real dataclasses and checks the rest: unknown keys, the declared bounds of
every field (:func:`admitsim.params.check_params`), then each schema's own cross-field rules
(its ``check`` method). It raises :class:`ConfigError` with one line that names the key, the
value given and what is allowed. Nothing runs before :func:`validate` passes.
"""

from __future__ import annotations

import contextlib
import difflib
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from admitsim.backends.base import BackendConf
from admitsim.backends.faults import FaultsConf
from admitsim.core.contact import ContactConf
from admitsim.core.estimator import EstimatorConf
from admitsim.core.rotation import RotConf
from admitsim.core.sequencer import TaskConf
from admitsim.disturbances import DisturbanceConf, PushConf
from admitsim.params import ParamError, check_params, check_value, flag, info_of, param
from admitsim.sensors import SensorConf

__all__ = [
    "BackendConf",
    "ConfigError",
    "EstimatorConf",
    "ExperimentPreset",
    "FaultsConf",
    "PayloadConf",
    "SensorConf",
    "TaskConf",
    "TrialConf",
    "register_configs",
    "validate",
]

#: A user's configuration mistake. ``str(err)`` is the one line shown to the user.
ConfigError = ParamError


# --------------------------------------------------------------------------------------------
# Schema
# --------------------------------------------------------------------------------------------


@dataclass
class ExperimentPreset:
    """One of the paper's experiments (Table 1): stiffness and compensation."""

    k: float = param(300.0, unit="N/m", gt=0, help="virtual stiffness")
    compensation: Any = flag(False, help="mass compensation on")


@dataclass
class PayloadConf:
    """The unknown payload (``payload.*``): its true mass (the estimator never sees it), size,
    friction, shape and centre of mass (the controller never sees them either).

    Frames: ``com_offset_m`` is the centre of mass relative to the TCP (the grasp centre,
    between the finger pads) in the gripper (TCP/tool) frame: tool z out of the flange (down
    in the task), the fingers closing along tool y, tool x along the base x in the task's
    tool-down pose. In the scene the payload rests so that, once grasped at the grasp
    waypoint, its centre of mass is there: ``r_base = R_tcp @ com_offset_m``.

    Shapes (both uniform boxes of ``mass``, built by :func:`admitsim.backends.sim.scene_layout`):

    * ``cube``: the paper's box of ``size``, centred between the fingers. A non-zero
      ``com_offset_m`` shifts its centre of mass inside the box (a loaded box), within its
      half extents; its inertia is then the uniform box's, about the shifted centre of mass.
    * ``bar``: a bar held at one end, along the tool x: the grasped end is the cube's
      cross-section (``size`` y, z) and ``size[0] / 2`` of it lies behind the grasp centre (the
      handle between the pads); it reaches ``2 |com_offset_m[0]| + size[0] / 2`` ahead, so its
      geometric centre and centre of mass are at ``com_offset_m``: length
      ``2 |com_offset_m[0]| + size[0]``, the uniform bar's inertia. Along tool y it would
      cross a finger and along tool z the housing or the table, so its offset is ``[x, 0, 0]``
      (``x < 0`` points it back toward the robot). With ``x = 0`` it is the cube.
    """

    mass: float = param(1.5, unit="kg", ge=0.01, le=5.0,
                        help="true payload mass (UR5e rated payload 5 kg)")
    size: list[float] = param([0.05, 0.05, 0.05], unit="m", length=3, ge=0.005, le=0.3,
                              help="box size x, y, z (a bar: its grasped end, y and z its "
                              "cross-section); y, across the fingers, within their stroke")
    friction: float = param(1.0, gt=0, help="friction coefficient of the payload")
    shape: str = param("cube", choices=("cube", "bar"),
                       help="cube (the paper's box; com_offset_m shifts its centre of mass "
                       "inside it) or bar (a uniform bar held at one end, along the tool x, "
                       "its centre of mass at com_offset_m = [x, 0, 0])")
    com_offset_m: list[float] = param(
        [0.0, 0.0, 0.0], unit="m", length=3, ge=-0.3, le=0.3,
        help="centre of mass relative to the TCP (grasp centre), gripper (tool) frame")

    def check(self) -> None:
        """The payload fits between the open fingers, and the offset fits the shape (after
        the per-field bounds): inside the cube's box, or along the bar's axis (tool x)."""
        from admitsim.robots.ur5e import GRIPPER

        if float(self.size[1]) >= GRIPPER.stroke:
            raise ConfigError("payload.size[1]", float(self.size[1]),
                              f"expected < {GRIPPER.stroke:g} m: the width across the fingers, "
                              "which open that far (2F-140)")
        r = [float(v) for v in self.com_offset_m]
        if self.shape == "cube":
            half = [float(s) / 2 for s in self.size]
            if any(abs(ri) > hi for ri, hi in zip(r, half)):
                raise ConfigError("payload.com_offset_m", r,
                                  f"outside the cube (half size {half}): use payload.shape=bar "
                                  "for a centre of mass beyond the grasped box")
        elif r[1] != 0.0 or r[2] != 0.0:
            raise ConfigError("payload.com_offset_m", r,
                              "a bar lies along the tool x (the fingers close along y, tool z "
                              "meets the housing or the table): expected [x, 0, 0]")


#: The bounds of a stiffness value, per axis (a list of three, or one for all axes).
_K_BOUNDS = dict(unit="N/m", gt=0.0, le=1e5)


@dataclass
class TrialConf:
    """One trial. ``k`` and ``compensation`` follow the chosen ``exp`` unless given."""

    exp: Any = param(3, help="the paper's experiment (a key of experiments): picks k and "
                     "compensation")
    experiments: dict[str, ExperimentPreset] = param(
        {}, help="the presets exp picks from (conf/config.yaml has the paper's 1..4)")
    k: Any = param("${oc.select:'experiments.${exp}.k'}", **_K_BOUNDS,
                   help="virtual stiffness K: one number, or [kx, ky, kz] (the rule is "
                   "diagonal)")
    compensation: Any = param("${oc.select:'experiments.${exp}.compensation'}", kind=bool,
                              help="mass compensation (the excitation force, Eq. 11)")
    inertia_compensation: Any = flag(
        False, help="F_exc also cancels the payload's and gripper's inertia on x, y and z "
        "(this project's extension of Eq. 11; not in the paper)")
    m: float = param(4.0, unit="kg", ge=0.01, le=1000.0, help="virtual mass M")
    damping_ratio: float = param(1.0, gt=0, help="B = 2 zeta sqrt(M K) (Eq. 15)")
    b: float | None = param(None, unit="N·s/m", gt=0,
                            help="virtual damping B; overrides damping_ratio when given")
    tracking_gain: float = param(10.0, unit="1/s", ge=0.0, le=100.0,
                                 help="pulls the TCP onto p_a (the drift of speedL tracking)")
    anti_windup: Any = flag(False, help="hold p_a to the arm's envelope (backend.speed_cap, "
                            "backend.acceleration), so it never runs ahead of the TCP")
    orientation_gain: float = param(2.0, unit="1/s", ge=0.0, le=100.0,
                                    help="holds the tool's start orientation")
    seed: int = param(0, ge=0, lt=2**32, help="seed of the sensor noise and faults")
    stability_check: str = param(
        "warn", choices=("off", "warn", "refuse"),
        help="predict the loop's stability before a trial (admitsim.stability): off, warn "
        "(one line, the trial runs), or refuse (exit 2)")
    overwrite: Any = flag(False, help="replace the run (a sweep: the jobs' runs) the output "
                          "folder already holds; otherwise such a folder is refused")
    max_duration_s: float = param(60.0, unit="s", gt=0,
                                  help="simulated time before a trial is stopped")
    settle_s: float = param(3.0, unit="s", gt=0,
                            help="time after the lift at which the sag window ends")
    rmse_steps: int = param(500, ge=1, le=10**6,
                            help="control steps from the lift for the RMSE (Eq. 16)")
    payload: PayloadConf = param(PayloadConf())
    task: TaskConf = param(TaskConf())
    estimator: EstimatorConf = param(EstimatorConf())
    backend: BackendConf = param(BackendConf())
    faults: FaultsConf = param(FaultsConf())
    push: PushConf = param(PushConf())
    disturbance: DisturbanceConf = param(DisturbanceConf())
    rot: RotConf = param(RotConf())
    contact: ContactConf = param(ContactConf())

    @property
    def k_xyz(self) -> list[float]:
        """The stiffness per axis, N/m (``k`` given as one number applies to all three)."""
        k = self.k
        return [float(v) for v in k] if isinstance(k, (list, tuple)) else [float(k)] * 3

    def check(self) -> None:
        """The rules that involve several fields or sections (after the per-field bounds)."""
        if self.k is None:
            raise ConfigError("k", None, "no stiffness: give k=... or a known exp")
        if isinstance(self.k, (list, tuple)):
            if len(self.k) != 3:
                raise ConfigError("k", list(self.k), "expected one number or a list of 3")
            for i, v in enumerate(self.k):
                check_value(f"k[{i}]", v, float, _field_info("k"))
        else:
            check_value("k", self.k, float, _field_info("k"))
        if self.compensation is None:
            raise ConfigError("compensation", None, "expected true or false")
        self.task.check()
        self.rot.check()
        self.disturbance.check(self)
        self.backend.check(self)


def _field_info(name: str):
    return info_of(next(f for f in fields(TrialConf) if f.name == name))


#: The entries :func:`register_configs` put in the ConfigStore, by (group, name).
_registered: dict[tuple[str | None, str], Any] = {}


def register_configs() -> None:
    """Register the schemas in Hydra's ConfigStore: ``trial_schema`` (``conf/config.yaml``
    extends it) and one option of the ``backend`` group per registered backend.

    Once per process: turning the dataclasses into configs takes about 0.15 s. A schema is
    stored again whenever the entry there is not the one stored here: the store was cleared
    or replaced (``Singleton.set_state`` in a launcher's worker) or something else was stored
    under the name.
    """
    from hydra.core.config_store import ConfigStore

    # admitsim's sweeper and launcher (conf/config.yaml's hydra/sweeper, hydra/launcher),
    # stored here as well as by their plugins: Hydra finds plugins by listing the
    # hydra_plugins folders on sys.path, and an editable install's (``pip install -e .``) is
    # not a folder there but a module that setuptools' finder maps, which the imports below
    # reach and the listing does not.
    from hydra_plugins.admitsim_launcher.launcher import AdmitsimLauncherConf
    from hydra_plugins.admitsim_sweeper.sweeper import AdmitsimSweeperConf

    from admitsim.backends import backend_schemas

    cs = ConfigStore.instance()
    schemas: list[tuple[str | None, str, type]] = [(None, "trial_schema", TrialConf),
                                                   ("hydra/sweeper", "admitsim",
                                                    AdmitsimSweeperConf),
                                                   ("hydra/launcher", "admitsim",
                                                    AdmitsimLauncherConf)]
    schemas += [("backend", name, schema) for name, schema in backend_schemas().items()]
    for group, name, schema in schemas:
        entry = _stored_entry(cs, group, name)
        if entry is None or entry is not _registered.get((group, name)):
            cs.store(group=group, name=name, node=schema, provider="admitsim")
            _registered[(group, name)] = _stored_entry(cs, group, name)


def _stored_entry(cs, group: str | None, name: str):
    """The ConfigStore's entry ``group/name``, or None (without copying it, as ``load`` does)."""
    entries = cs.repo
    for part in group.split("/") if group else ():
        entries = entries.get(part) if isinstance(entries, dict) else None
    return entries.get(f"{name}.yaml") if isinstance(entries, dict) else None


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def validate(cfg: DictConfig | TrialConf) -> TrialConf:
    """Check a composed config and return it as a :class:`TrialConf` of real dataclasses.

    Raises
    ------
    ConfigError
        On the first bad value, with a one-line message naming key, value and what is allowed.
    """
    if isinstance(cfg, TrialConf):
        tc = cfg
    else:
        tc = _typed(cfg)
    check_params(tc)
    tc.check()
    return tc


def _typed(cfg: DictConfig) -> TrialConf:
    from admitsim.backends import BACKENDS, backend_schemas

    cfg = cfg.copy()
    if "hydra" in cfg:
        OmegaConf.set_struct(cfg, False)
        cfg.pop("hydra")
    exp = cfg.get("exp")
    known = list(cfg.get("experiments", {}).keys())
    if exp is not None and str(exp) not in known:
        raise ConfigError("exp", exp, f"expected one of {', '.join(known)}")
    if exp is None:
        for key in ("k", "compensation"):
            with contextlib.suppress(OmegaConfBaseException):
                if cfg.get(key) is None:
                    raise ConfigError(key, None, "a value is required: exp=null picks no "
                                      "experiment to take it from")
    backend = cfg.get("backend")
    name = backend.get("name") if isinstance(backend, DictConfig) else None
    if name not in BACKENDS:
        raise ConfigError("backend", name, f"expected one of {', '.join(BACKENDS)}")
    schema = backend_schemas()[name]
    try:
        if not (OmegaConf.get_type(cfg) is TrialConf and OmegaConf.get_type(backend) is schema):
            # An untyped config (not composed on the schema): type it first.
            merged = OmegaConf.merge(OmegaConf.structured(schema), backend)
            OmegaConf.set_struct(cfg, False)
            cfg.backend = merged
            cfg = OmegaConf.merge(OmegaConf.structured(TrialConf), cfg)
        _unknown_keys(OmegaConf.to_container(cfg, resolve=False), TrialConf, "", schema)
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as err:
        raise _omegaconf_error(err, cfg) from None


def _unknown_keys(raw: Any, cls: type, prefix: str, backend: type) -> None:
    """A key the schema does not declare (``+kk=1800`` for ``k``) is a mistake, not a value
    to ignore: Hydra's ``+`` adds it to the config, and nothing would ever read it.

    ``raw`` is the config as plain containers (unresolved), ``cls`` the dataclass it must
    follow, ``backend`` the schema of the chosen backend.
    """
    if not isinstance(raw, dict):
        return
    sample = cls()
    names = [f.name for f in fields(cls)]
    for key, value in raw.items():
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean {prefix}{close[0]}?" if close else ""
            raise ConfigError(f"{prefix}{key}", value,
                              f"unknown key{hint}; --help lists every key")
        child = backend if key == "backend" and cls is TrialConf else type(getattr(sample, key))
        if key == "experiments" and cls is TrialConf and isinstance(value, dict):
            for name, preset in value.items():
                _unknown_keys(preset, ExperimentPreset, f"{prefix}{key}.{name}.", backend)
        elif is_dataclass(child):
            _unknown_keys(value, child, f"{prefix}{key}.", backend)


def _omegaconf_error(err: OmegaConfBaseException, cfg: DictConfig | None = None) -> ConfigError:
    """OmegaConf's type error as a one-line ConfigError: the key and value it names, and what
    the schema's type allows (from the type OmegaConf names, in words). An interpolation that
    cannot be resolved (``k=${oops}``) is named as written, with what it lacks."""
    from omegaconf.errors import InterpolationResolutionError

    key = getattr(err, "full_key", None) or "config"
    value = getattr(err, "value", None)
    if isinstance(err, InterpolationResolutionError):
        raw = None
        if cfg is not None and key != "config":
            with contextlib.suppress(Exception):
                node: Any = cfg
                for part in key.split("."):
                    node = node._get_node(part)  # noqa: SLF001 - the value as written
                raw = node._value()  # noqa: SLF001
        why = (str(getattr(err, "msg", "") or err).splitlines() or [""])[0]
        return ConfigError(key, raw if raw is not None else value,
                           f"an interpolation that cannot be resolved: {why[:120]}")
    return ConfigError(key, value, expected_for(err))


def expected_for(err: OmegaConfBaseException) -> str:
    """What the field OmegaConf could not fill allows, in words."""
    msg = getattr(err, "msg", "") or str(err)
    for hint, words in (("Float", "expected a number"), ("Integer", "expected an integer"),
                        ("Boolean", "expected true or false"), ("String", "expected a string")):
        if f"to {hint}" in msg:
            return words
    for hint, words in (("float", "expected a number"), ("int", "expected an integer"),
                        ("bool", "expected true or false"), ("str", "expected a string")):
        if f"'{hint}'" in msg:
            return words
    if "ListConfig" in msg or "list" in msg.lower():
        return "expected a list"
    return "invalid value for this key's type"
