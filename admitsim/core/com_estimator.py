"""The payload's mass and centre of mass from the whole wrench (issue 17, part 3).

Pure NumPy, no simulator: the controller feeds it conditioned samples and reads
:meth:`ComEstimator.estimate`.

Model. The payload is a rigid body held by the gripper, its centre of mass at ``r`` (m) from
the TCP, in the gripper (TCP, tool) frame. In this project's sign (:mod:`admitsim.backends.base`:
the wrench is what the tool side exerts *on the robot*) the payload exerts

    f = -m (p'' - g)            (N; a hanging mass at rest reads f_z,base = -m g)
    τ = r × f                   (N·m, about the TCP)

where ``p'' - g`` is the accelerometer's specific force (``+9.81`` up at rest). The torque
holds when the payload's angular acceleration and rate are negligible (``I ω' + ω × I ω``
about its centre of mass ≈ 0): feed samples with the arm settled or moving slowly.
``r × f = -f × r = -[f]ₓ r``, so each sample gives three linear equations ``-[f]ₓ r = τ`` in
``r``; stacked over samples, least squares:

    AᵀA = Σ [f]ₓᵀ[f]ₓ = Σ (|f|² I - f fᵀ)        Aᵀb = Σ [f]ₓ τ = Σ f × τ

kept as running sums (``Σ f fᵀ``, ``Σ τ τᵀ``, ``Σ f τᵀ``: 21 numbers, and two for the
mass), so an update costs O(1) (15 µs in CPython) and nothing grows at 500 Hz;
:meth:`ComEstimator.estimate` solves the 3 × 3 problem (an eigendecomposition: 0.5-0.7 ms
on the shared machine): call it per block of the filter, not every tick.
Uncertainty: the residuals ``e = τ - r × f`` give their 3 × 3 covariance ``Σ_e = Σ e eᵀ /
(n - rank / 3)`` from the same sums, and ``Cov r = (AᵀA)⁻¹ (Σ [f]ₓᵀ Σ_e [f]ₓ) (AᵀA)⁻¹``;
with isotropic independent residuals (``Σ_e = σ² I``, ``σ² = RSS / (3 n - rank)``) this is
the textbook ``σ² (AᵀA)⁻¹``. The full ``Σ_e`` matters because the force's noise enters the
residual as ``r × δf``, larger across ``r`` than along it: with the plain formula the error
of one component was 1.2 times its ``r_std``, of another 0.7 times. ``r_std`` is the square
root of the diagonal. The force's noise also biases ``r`` (errors in variables). Independent
noise shrinks it by ``2 σ_f² / (λ / n)``, 6.5e-4 of ``r_z`` for 0.1 N of noise on 15 N at ±25°
(26 µm at 0.04 m). A wrist sensor's force noise arises at the flange, though, and reaches the
torque about the TCP as ``-h ẑ × δf``. The correlation that makes is larger: −0.17 mm of
``r_z`` in the ±25° reorientation of ``docs/six_axes.md`` (a Monte Carlo of a trial's own
samples; 5 µm without it), a quarter of ``r_std`` there, and immaterial beside the 5 mm
asked of the fit.

Frames. ``r`` is constant only in the tool frame (in the base frame it turns with the wrist),
so every vector goes in in the tool frame: with ``R = rotvec_to_matrix(tcp_pose[3:])`` (tool
to base, :mod:`admitsim.frames`), ``f_tool = Rᵀ f_base``, ``τ_tool = Rᵀ τ_base`` (the torque
about the TCP, as the backends report it), ``a_tool = Rᵀ accel_base``.

The gripper. :meth:`ComEstimator.update` takes the measured wrench (gripper and payload) and,
separately, the gripper's own contribution at that sample, and subtracts it: ``f = f_meas -
f_grip``, ``τ = τ_meas - τ_grip``. For a gripper of mass ``m_g`` with its centre of mass at
``r_g`` (tool frame): ``f_grip = -m_g a_tool`` (``= m_g Rᵀ g`` at rest) and ``τ_grip =
r_g × f_grip``. A backend whose wrench leaves the gripper out (``wrench_includes_gripper``
False) passes zeros. The mass is the payload's alone.

Mass. Least squares of the payload force against the specific force in all three axes,
``m = -Σ f·a / Σ a·a``, when ``specific_force_tool`` is given; without it the sample is taken
as static (``a = g`` along ``-f``: ``m = mean |f| / g``), which is wrong by the arm's
acceleration over ``g`` while it moves.

Observability (what each motion makes observable). One orientation: ``f`` keeps one
direction ``u`` in the tool frame and ``τ = r × f`` does not see the component of ``r`` along
``u`` (the payload's weight acts along a line; where on the line the centre of mass lies
makes no torque). ``AᵀA = Σ |f|² (I - u uᵀ)`` then has rank 2.

* Upright (the paper's pose: the tool axis z pointing down, gravity along +z of the tool):
  ``r_x`` and ``r_y`` (the offset across the tool axis), not ``r_z`` (how far below the TCP).
* A tilt by θ about an axis across the tool axis (a base horizontal axis: ``task.orientations``
  rotate about base axes, :mod:`admitsim.core.sequencer`) turns gravity in the tool frame by
  θ: together with the upright pose all three components, ``r_z`` with the smallest
  eigenvalue, ``|f|² (1 - cos θ)`` per sample pair (its standard error ∝ 1 / sin θ).
* Tilts about two horizontal axes (``conf/scenario/reorient.yaml``: ±25° about base x and y)
  spread gravity over a cone: ``r_x``, ``r_y`` and ``r_z`` with well-balanced errors; with
  upright and the four tilts ``λ_min / λ_max = 4 sin²θ / (5 - 2 sin²θ) = 0.15`` (condition 6.5).
* A rotation about the vertical (the tool axis when upright) does not move gravity in the
  tool frame: it adds nothing. Sideways accelerations turn ``f`` by ``|p''| / g`` (0.5 m/s²:
  3°) and add a little, within the rigid-body assumption above.

The estimate is *observable* once ``λ_max / λ_min`` of ``AᵀA`` is at most ``max_condition``
(1000 by default: two poses about 3.6° apart). Before that :meth:`estimate` still returns the
minimum-norm solution (the point of the line of action nearest to the TCP), which gives the
right gravity torque at the orientations seen so far, with ``observable`` False and
``r_std`` infinite for the components that lean on an unobserved direction.

Noise. The controller's moving averages correlate successive samples: give
``correlated_samples`` the filter's window and the covariance is scaled by it (the effective
number of independent samples is ``n / correlated_samples``); otherwise ``r_std`` is too
small by ``sqrt(window)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from admitsim.frames import G

__all__ = ["ComEstimate", "ComEstimator"]


def _skew(v) -> np.ndarray:
    """``[v]ₓ``: ``[v]ₓ w = v × w``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


_E = np.stack([_skew(e) for e in np.eye(3)])  # [e_a]ₓ for the unit vectors, (3, 3, 3)
_ET = _E.transpose(0, 2, 1)  # their transposes


@dataclass(frozen=True)
class ComEstimate:
    """The estimate of the payload's centre of mass and mass.

    Attributes
    ----------
    r : (3,) ndarray
        Centre of mass from the TCP, gripper (tool) frame, m. While not ``observable``: the
        minimum-norm solution (no component along the unobserved directions).
    r_std : (3,) ndarray
        Standard error of ``r`` per component, m (from the residual variance and
        ``(AᵀA)⁻¹``, scaled by ``correlated_samples``); ``inf`` for a component that is not
        observable yet.
    mass_kg : float
        Payload mass, kg (least squares of ``f = -m (p'' - g)``, gripper removed).
    mass_std_kg : float
        Its standard error, kg.
    n : int
        Samples in the fit.
    condition : float
        ``λ_max / λ_min`` of ``AᵀA`` (``inf`` with rank < 3): large means ``r`` is not (yet)
        observable along the eigenvector of ``λ_min``.
    observable : bool
        ``condition <= max_condition``: every component of ``r`` is determined.
    residual_nm : float
        RMS torque residual per axis, N·m (the sensor's torque noise when the model holds;
        more means a contact or a moving payload).
    """

    r: np.ndarray
    r_std: np.ndarray
    mass_kg: float
    mass_std_kg: float
    n: int
    condition: float
    observable: bool
    residual_nm: float


def _three(name: str, v) -> tuple[float, float, float]:
    try:
        x, y, z = (float(c) for c in v)
    except (TypeError, ValueError):
        raise ValueError(f"ComEstimator.update: {name} must be 3 numbers, got {v!r}") from None
    return x, y, z


class ComEstimator:
    """Least squares of ``τ = r × f`` for the payload's centre of mass, and of ``f = -m a``
    for its mass, over the samples fed while the gripper carries (see the module docstring).

    Parameters
    ----------
    min_samples : int
        :meth:`estimate` returns None below this many samples (250: 0.5 s at 500 Hz).
    max_condition : float
        ``r`` is observable once ``λ_max / λ_min`` of ``AᵀA`` is at most this (> 1).
    correlated_samples : int
        Consecutive samples over which the noise is correlated (the moving average's window,
        ``estimator.force_window``); the covariance is scaled by it. 1: independent samples.
    min_force_n : float
        Samples whose payload force ``|f|`` is below this (N) are skipped: they carry no
        information about ``r`` (an empty gripper, a payload still on the table).
    """

    def __init__(self, min_samples: int = 250, max_condition: float = 1e3,
                 correlated_samples: int = 1, min_force_n: float = 0.5) -> None:
        if isinstance(min_samples, bool) or not isinstance(min_samples, int) or min_samples < 2:
            raise ValueError(f"ComEstimator: min_samples must be an integer >= 2, got "
                             f"{min_samples!r}")
        if not (math.isfinite(max_condition) and max_condition > 1.0):
            raise ValueError(f"ComEstimator: max_condition must be > 1, got {max_condition!r}")
        if (isinstance(correlated_samples, bool) or not isinstance(correlated_samples, int)
                or correlated_samples < 1):
            raise ValueError(f"ComEstimator: correlated_samples must be an integer >= 1, got "
                             f"{correlated_samples!r}")
        if not (math.isfinite(min_force_n) and min_force_n >= 0.0):
            raise ValueError(f"ComEstimator: min_force_n must be >= 0, got {min_force_n!r}")
        self.min_samples = min_samples
        self.max_condition = float(max_condition)
        self.correlated_samples = correlated_samples
        self.min_force_n = float(min_force_n)
        self.reset()

    def reset(self) -> None:
        """Forget every sample (a new payload)."""
        self.n = 0  # samples in the fit
        self.skipped = 0  # samples below min_force_n
        # Σ f fᵀ and Σ τ τᵀ (upper triangles), Σ f τᵀ (all nine), Σ f·a, Σ a·a
        self._fxx = self._fyy = self._fzz = self._fxy = self._fxz = self._fyz = 0.0
        self._txx = self._tyy = self._tzz = self._txy = self._txz = self._tyz = 0.0
        self._p = [0.0] * 9  # row-major: Σ f_i τ_j at 3 i + j
        self._fa = self._aa = 0.0

    def update(self, force_tool, torque_tool, gripper_force_tool, gripper_torque_tool,
               specific_force_tool=None) -> None:
        """Add one conditioned sample (the gripper carries; the arm settled or slow).

        Parameters
        ----------
        force_tool : (3,) sequence of float
            Measured force, tool frame, N (what the tool side exerts on the robot: gripper,
            payload).
        torque_tool : (3,) sequence of float
            Measured torque about the TCP, tool frame, N·m.
        gripper_force_tool, gripper_torque_tool : (3,) sequence of float
            The gripper's own contribution to those at this sample, subtracted (zeros if the
            reading leaves the gripper out): ``-m_g a_tool`` and ``r_g × (-m_g a_tool)``.
        specific_force_tool : (3,) sequence of float, optional
            Accelerometer ``p'' - g``, tool frame, m/s², for the mass fit; None: the sample
            is taken as static.

        Raises
        ------
        ValueError
            A vector that is not 3 finite numbers (nothing is added).
        """
        fx, fy, fz = _three("force_tool", force_tool)
        tx, ty, tz = _three("torque_tool", torque_tool)
        gx, gy, gz = _three("gripper_force_tool", gripper_force_tool)
        hx, hy, hz = _three("gripper_torque_tool", gripper_torque_tool)
        fx, fy, fz, tx, ty, tz = fx - gx, fy - gy, fz - gz, tx - hx, ty - hy, tz - hz
        if specific_force_tool is not None:
            ax, ay, az = _three("specific_force_tool", specific_force_tool)
        else:
            ax = ay = az = 0.0
        if not math.isfinite(fx + fy + fz + tx + ty + tz + ax + ay + az):
            raise ValueError("ComEstimator.update: a non-finite sample (nan or inf)")
        ff = fx * fx + fy * fy + fz * fz
        if ff < self.min_force_n * self.min_force_n:
            self.skipped += 1
            return
        self.n += 1
        self._fxx += fx * fx
        self._fyy += fy * fy
        self._fzz += fz * fz
        self._fxy += fx * fy
        self._fxz += fx * fz
        self._fyz += fy * fz
        self._txx += tx * tx
        self._tyy += ty * ty
        self._tzz += tz * tz
        self._txy += tx * ty
        self._txz += tx * tz
        self._tyz += ty * tz
        p = self._p
        p[0] += fx * tx
        p[1] += fx * ty
        p[2] += fx * tz
        p[3] += fy * tx
        p[4] += fy * ty
        p[5] += fy * tz
        p[6] += fz * tx
        p[7] += fz * ty
        p[8] += fz * tz
        if specific_force_tool is not None:
            self._fa += fx * ax + fy * ay + fz * az
            self._aa += ax * ax + ay * ay + az * az
        else:  # static: a = g along -f, so f·a = -|f| g and a·a = g²
            self._fa -= math.sqrt(ff) * G
            self._aa += G * G

    def estimate(self) -> ComEstimate | None:
        """The fit so far, or None below ``min_samples`` samples (see :class:`ComEstimate`)."""
        n = self.n
        if n < self.min_samples:
            return None
        c = float(self.correlated_samples)
        ff = np.array([[self._fxx, self._fxy, self._fxz],
                       [self._fxy, self._fyy, self._fyz],
                       [self._fxz, self._fyz, self._fzz]])
        ata = np.trace(ff) * np.eye(3) - ff
        tt = np.array([[self._txx, self._txy, self._txz],
                       [self._txy, self._tyy, self._tyz],
                       [self._txz, self._tyz, self._tzz]])
        ft = np.array(self._p).reshape(3, 3)  # Σ f τᵀ
        atb = np.array([ft[1, 2] - ft[2, 1], ft[2, 0] - ft[0, 2], ft[0, 1] - ft[1, 0]])  # Σ f × τ
        lam, vec = np.linalg.eigh(ata)  # ascending
        lam_max = float(lam[-1])
        lam_min = float(lam[0])
        if not lam_max > 0.0:  # only zero forces (min_force_n = 0): nothing to fit
            return None
        condition = lam_max / lam_min if lam_min > 0.0 else math.inf
        seen = lam >= lam_max / self.max_condition
        rank = int(seen.sum())
        vs, ls = vec[:, seen], lam[seen]
        inv = (vs / ls) @ vs.T  # (AᵀA)⁻¹ on the observed directions
        r = inv @ atb
        # Residuals e = τ - [r]ₓ f: their 3 x 3 covariance from the sums (Σ e eᵀ = Σ ττᵀ -
        # Σ τ fᵀ [r]ₓᵀ - [r]ₓ Σ f τᵀ + [r]ₓ Σ f fᵀ [r]ₓᵀ), 3 n - rank degrees of freedom.
        rx = _skew(r)
        see = tt - ft.T @ rx.T - rx @ ft + rx @ ff @ rx.T
        see = 0.5 * (see + see.T)
        dof = 3 * n - rank
        cov_e = see * (3.0 / dof)
        rss = max(0.0, float(np.trace(see)))
        # Cov r = (AᵀA)⁻¹ (Σ [f]ₓᵀ Σ_e [f]ₓ) (AᵀA)⁻¹: the torque noise and the force noise
        # seen through r × δf are neither isotropic nor independent across axes, so the
        # residuals' full covariance is used; with Σ_e = σ² I it is σ² (AᵀA)⁻¹. The middle
        # factor is bilinear in f, so Σ f fᵀ gives it.
        h = np.tensordot(ff, _E, axes=(1, 0))  # h_a = Σ_b F_ab [e_b]ₓ
        mid = np.matmul(np.matmul(_ET, cov_e), h).sum(axis=0)
        cov_r = inv @ mid @ inv * c
        r_std = np.sqrt(np.maximum(np.diag(cov_r), 0.0))
        unseen = vec[:, ~seen]
        if unseen.size:
            # A component whose axis leans on an unobserved direction (beyond ~3°) is unknown.
            r_std[np.abs(unseen).max(axis=1) > 0.05] = math.inf
        var = rss / dof
        if self._aa > 0.0:
            m = -self._fa / self._aa
            rss_m = max(0.0, float(np.trace(ff)) - self._fa * self._fa / self._aa)
            m_std = math.sqrt(rss_m / (3 * n - 1) / self._aa * c)
        else:  # an accelerometer that read zero (free fall): no mass
            m = m_std = math.nan
        return ComEstimate(r=r, r_std=r_std, mass_kg=m, mass_std_kg=m_std, n=n,
                           condition=condition, observable=rank == 3,
                           residual_nm=math.sqrt(var))
