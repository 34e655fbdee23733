"""Stress and strain bookkeeping of the biaxial test (docs/physics.md).

Owns: ``History`` (a history as typed numpy columns), boundary stresses from wall forces, strains
from wall positions, q, the mobilised friction
angle, porosity, the inertial number, one history row per recorded step, and the peak summary of
a history. Pure numpy/math on a few scalars; no Taichi.

Conventions: SI, 2D with unit thickness (stress = force / (length * 1 m)), compression positive.
Walls are indexed 0 = left, 1 = right, 2 = bottom, 3 = top. sigma_1 is the axial (top/bottom)
stress, sigma_3 the lateral one. Strains are measured from the wall positions, so they include
the change of the wall-contact overlaps (docs/physics.md, "Units and signs"); the
reference state is the end of isotropic consolidation.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from taichidem.scene import exact
from taichidem.scene.validate import check_range

__all__ = [
    "HISTORY_COLUMNS",
    "History",
    "deviatoric",
    "dilatancy_angle",
    "friction_angle",
    "history_row",
    "inertial_number",
    "mean_stress",
    "peak_summary",
    "porosity",
    "strains",
    "wall_stresses",
]

#: Columns of a history row, in file order (docs/physics.md plus servo and rate diagnostics).
#: step [-], time [s], eps_a [-], eps_v [-], sigma_1 [Pa], sigma_3 [Pa], q [Pa], phi [deg],
#: porosity [-], coordination [-], kinetic_energy [J per m thickness], lateral_error [-],
#: inertial_number [-].
HISTORY_COLUMNS = (
    "step", "time", "eps_a", "eps_v", "sigma_1", "sigma_3", "q", "phi", "porosity",
    "coordination", "kinetic_energy", "lateral_error", "inertial_number",
)

#: History columns that may be NaN where the quantity is undefined (phi without confining
#: stress, the inertial number without pressure, ...); every other value a history writes is finite.
UNDEFINED_COLUMNS = ("phi", "inertial_number", "lateral_error", "coordination")

#: Out-of-plane thickness of the 2D model [m].
THICKNESS = 1.0


@dataclass(frozen=True)
class History:
    """A test's history: one numpy array per column, shape (row_count,) each, rows in time order.

    step [-] (int64), time [s], eps_a: axial strain (H0 - H) / H0 [-], compression positive;
    eps_v: volumetric strain -(A - A0) / A0 [-], contraction positive; sigma_1: axial stress
    (platen forces / W) [Pa]; sigma_3: lateral stress (side forces / H) [Pa]; q = sigma_1 -
    sigma_3 [Pa]; phi: mobilised friction angle asin(q / (sigma_1 + sigma_3)) [deg]; porosity [-];
    coordination: mean contacts per particle [-]; kinetic_energy [J per m]; lateral_error: the
    servo's worst relative miss of sigma_0 on a side wall [-]; inertial_number [-].
    """
    step: np.ndarray
    time: np.ndarray
    eps_a: np.ndarray
    eps_v: np.ndarray
    sigma_1: np.ndarray
    sigma_3: np.ndarray
    q: np.ndarray
    phi: np.ndarray
    porosity: np.ndarray
    coordination: np.ndarray
    kinetic_energy: np.ndarray
    lateral_error: np.ndarray
    inertial_number: np.ndarray

    @classmethod
    def from_rows(cls, rows) -> History:
        """From ``history_row`` dicts (an empty list gives an empty history)."""
        return cls(**{c: np.array([r[c] for r in rows], dtype=np.int64 if c == "step" else np.float64)
                      for c in HISTORY_COLUMNS})

    @classmethod
    def from_columns(cls, columns: Mapping) -> History:
        """From a mapping of column name to sequence (every column of HISTORY_COLUMNS)."""
        missing = [c for c in HISTORY_COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"history has no column(s) {missing}")
        return cls(**{c: np.asarray(columns[c], dtype=np.int64 if c == "step" else np.float64)
                      for c in HISTORY_COLUMNS})

    @property
    def row_count(self) -> int:
        return int(self.step.shape[0])

    def rows(self) -> list[dict]:
        """The rows as ``history_row`` dicts (plain Python numbers)."""
        return [{c: getattr(self, c)[i].item() for c in HISTORY_COLUMNS} for i in range(self.row_count)]


def _four(name: str, values) -> tuple[float, float, float, float]:
    """A length-4 per-wall sequence (left, right, bottom, top) as floats."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={values!r} must be 4 real numbers "
                         "(left, right, bottom, top)") from None
    if arr.shape != (4,):
        raise ValueError(f"{name} must have shape (4,) (left, right, bottom, top), "
                         f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={arr.tolist()!r} must be finite")
    left, right, bottom, top = (float(v) for v in arr)
    return left, right, bottom, top


def _scalar_or_array(x: np.ndarray):
    return float(x) if np.ndim(x) == 0 else x


def wall_stresses(wall_force, x_left: float, x_right: float, y_bottom: float,
                  y_top: float) -> tuple[float, float]:
    """Boundary stresses (sigma_1, sigma_3) [Pa] from the four wall forces.

    wall_force: normal force on each wall [N per m thickness], shape (4,) ordered left, right,
    bottom, top, each >= 0 (compressive). x_left < x_right, y_bottom < y_top: wall positions
    [m]. sigma_1 = (F_bottom + F_top) / (2 W), sigma_3 = (F_left + F_right) / (2 H) with the
    current W = x_right - x_left and H = y_top - y_bottom, unit thickness.
    """
    f_left, f_right, f_bottom, f_top = _four("wall_force", wall_force)
    if min(f_left, f_right, f_bottom, f_top) < 0.0:
        raise ValueError(f"wall_force={[f_left, f_right, f_bottom, f_top]!r} must be >= 0 "
                         "(compressive normal forces)")
    width = check_range("x_right", x_right) - check_range("x_left", x_left)
    height = check_range("y_top", y_top) - check_range("y_bottom", y_bottom)
    if not width > 0.0:
        raise ValueError(f"x_right - x_left = {width!r} must be > 0 (x_left={x_left!r}, "
                         f"x_right={x_right!r})")
    if not height > 0.0:
        raise ValueError(f"y_top - y_bottom = {height!r} must be > 0 (y_bottom={y_bottom!r}, "
                         f"y_top={y_top!r})")
    sigma_1 = (f_bottom + f_top) / (2.0 * width * THICKNESS)
    sigma_3 = (f_left + f_right) / (2.0 * height * THICKNESS)
    return sigma_1, sigma_3


def strains(height: float, width: float, height_ref: float,
            width_ref: float) -> tuple[float, float]:
    """Axial and volumetric (area) strain (eps_a, eps_v) [-], compression positive.

    height, width: current H, W [m] > 0; height_ref, width_ref: H0, W0 [m] > 0 at the end of
    isotropic consolidation. eps_a = (H0 - H) / H0; eps_v = (A0 - A) / A0 with A = H W, so
    eps_v > 0 is contraction and a falling eps_v is dilatancy.
    """
    h = check_range("height", height, low=0, low_open=True)
    w = check_range("width", width, low=0, low_open=True)
    h0 = check_range("height_ref", height_ref, low=0, low_open=True)
    w0 = check_range("width_ref", width_ref, low=0, low_open=True)
    area_ref = h0 * w0
    return (h0 - h) / h0, (area_ref - h * w) / area_ref


def deviatoric(sigma_1, sigma_3):
    """Deviator stress q = sigma_1 - sigma_3 [Pa]; scalars or arrays of the same shape."""
    return _scalar_or_array(np.asarray(sigma_1, dtype=float) - np.asarray(sigma_3, dtype=float))


def dilatancy_angle(eps_a, eps_v, window: float = 0.01) -> float:
    """Peak dilatancy angle psi_max [deg] of a shear curve eps_v(eps_a) (compression positive).

    In plane strain eps_v = eps_1 + eps_3 and the shear strain gamma = eps_1 - eps_3 = 2 eps_a -
    eps_v, so sin psi = -d eps_v / d gamma = -s / (2 - s) with s = d eps_v / d eps_a. s is the
    least-squares slope over every run of consecutive points spanning at least ``window`` of
    eps_a (> 0; a single step between rows is too noisy); psi_max is the largest psi over them
    (negative where the sample only contracts). NaN with fewer than 2 points in any window.
    """
    a = np.asarray(eps_a, dtype=float)
    v = np.asarray(eps_v, dtype=float)
    if a.shape != v.shape or a.ndim != 1:
        raise ValueError(f"eps_a and eps_v must be 1-D of one length, got shapes {a.shape} and {v.shape}")
    w = check_range("window", window, low=0, low_open=True)
    slopes = []
    j = 0
    for i in range(len(a)):
        j = max(j, i + 1)
        while j < len(a) and a[j] - a[i] < w:
            j += 1
        if j >= len(a):
            break
        x, y = a[i:j + 1], v[i:j + 1]
        dx = x - x.mean()
        slopes.append(float(np.dot(dx, y - y.mean()) / np.dot(dx, dx)))
    if not slopes:
        return math.nan
    s = np.array(slopes)
    return float(np.degrees(exact.asin(np.clip(-s / (2.0 - s), -1.0, 1.0))).max())


def mean_stress(sigma_1, sigma_3):
    """2D mean stress p = (sigma_1 + sigma_3) / 2 [Pa]; scalars or arrays."""
    return _scalar_or_array(0.5 * (np.asarray(sigma_1, dtype=float)
                                   + np.asarray(sigma_3, dtype=float)))


def friction_angle(sigma_1, sigma_3):
    """Mobilised friction angle phi = asin((s1 - s3) / (s1 + s3)) [deg]; scalars or arrays.

    NaN where s1 + s3 <= 0 (no confining stress: the angle is undefined); the ratio is clipped
    to [-1, 1] so that a slightly tensile-looking reading cannot make asin fail.
    """
    s1 = np.asarray(sigma_1, dtype=float)
    s3 = np.asarray(sigma_3, dtype=float)
    total = s1 + s3
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(total > 0.0, (s1 - s3) / np.where(total > 0.0, total, 1.0), np.nan)
    phi = np.degrees(exact.asin(np.clip(ratio, -1.0, 1.0)))
    return _scalar_or_array(phi)


def porosity(solid_area: float, height: float, width: float) -> float:
    """Porosity n = 1 - A_solid / (H W) [-] of the box between the walls.

    solid_area: total particle (polygon) area [m^2], >= 0; height, width: H, W [m] > 0.
    """
    a = check_range("solid_area", solid_area, low=0)
    h = check_range("height", height, low=0, low_open=True)
    w = check_range("width", width, low=0, low_open=True)
    return 1.0 - a / (h * w)


def inertial_number(strain_rate: float, mean_diameter: float, density: float,
                    mean_stress: float) -> float:
    """Inertial number I = eps_dot d sqrt(rho / p) [-] (docs/physics.md).

    strain_rate: |eps_dot| [1/s], >= 0; mean_diameter: d [m] > 0; density: rho [kg/m^3] > 0;
    mean_stress: 2D p = (s1 + s3) / 2 [Pa]. I < 1e-3 is quasi-static. p <= 0 (an unconfined
    sample) gives inf; a zero strain rate gives 0 whatever p (nothing is being sheared).
    """
    rate = abs(check_range("strain_rate", strain_rate))
    d = check_range("mean_diameter", mean_diameter, low=0, low_open=True)
    rho = check_range("density", density, low=0, low_open=True)
    p = check_range("mean_stress", mean_stress)
    if rate == 0.0:
        return 0.0
    if p <= 0.0:
        return math.inf
    return rate * d * math.sqrt(rho / p)


def history_row(*, step: int, time: float, wall_position, wall_force, height_ref: float,
                width_ref: float, solid_area: float, coordination: float,
                kinetic_energy: float, strain_rate: float, mean_diameter: float,
                density: float, target_lateral_stress: float) -> dict:
    """One history row (a dict keyed by ``HISTORY_COLUMNS``) from the raw state of a step.

    step: step count [-] >= 0; time [s]; wall_position: (x_left, x_right, y_bottom, y_top) [m];
    wall_force: normal force per wall [N per m thickness], shape (4,), left, right, bottom, top;
    height_ref, width_ref: H0, W0 [m] at the end of consolidation; solid_area: particle area
    [m^2]; coordination: mean contacts per particle [-]; kinetic_energy: [J per m thickness];
    strain_rate: axial eps_dot [1/s] (0 while not shearing); mean_diameter: d [m];
    density: rho [kg/m^3]; target_lateral_stress: the servo target sigma_3 [Pa] > 0.
    lateral_error = max over the left and right walls of |sigma_wall - target| / target, with
    sigma_wall = F_wall / (H * 1 m).
    """
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise ValueError(f"step={step!r} must be an integer >= 0")
    x_left, x_right, y_bottom, y_top = _four("wall_position", wall_position)
    force = _four("wall_force", wall_force)
    target = check_range("target_lateral_stress", target_lateral_stress, low=0, low_open=True)
    sigma_1, sigma_3 = wall_stresses(force, x_left, x_right, y_bottom, y_top)
    height = y_top - y_bottom
    width = x_right - x_left
    eps_a, eps_v = strains(height, width, height_ref, width_ref)
    lateral_error = max(abs(force[i] / (height * THICKNESS) - target) / target for i in (0, 1))
    return {
        "step": int(step),
        "time": check_range("time", time),
        "eps_a": eps_a,
        "eps_v": eps_v,
        "sigma_1": sigma_1,
        "sigma_3": sigma_3,
        "q": sigma_1 - sigma_3,
        "phi": friction_angle(sigma_1, sigma_3),
        "porosity": porosity(solid_area, height, width),
        "coordination": check_range("coordination", coordination, low=0),
        "kinetic_energy": check_range("kinetic_energy", kinetic_energy, low=0),
        "lateral_error": lateral_error,
        "inertial_number": inertial_number(strain_rate, mean_diameter, density,
                                           0.5 * (sigma_1 + sigma_3)),
    }


def _column(rows, name: str) -> np.ndarray:
    if isinstance(rows, History):
        return np.asarray(getattr(rows, name), dtype=float)
    if isinstance(rows, Mapping):
        if name not in rows:
            raise ValueError(f"history has no column {name!r}")
        return np.asarray(rows[name], dtype=float)
    try:
        return np.asarray([row[name] for row in rows], dtype=float)
    except KeyError:
        raise ValueError(f"a history row has no column {name!r}") from None


def peak_summary(history_rows) -> dict:
    """Peak and end values of a shear history.

    history_rows: a ``History``, a list of ``history_row`` dicts or a dict of column arrays,
    non-empty. Returns peak_q [Pa] = max q; eps_a_at_peak [-] = eps_a at that row (first one if
    tied); peak_phi [deg] = max mobilised friction angle (NaN rows ignored; with sigma_3 held by
    the servo it sits at or next to the peak-q row); max_contraction [-] = max eps_v;
    final_eps_v [-] = eps_v of the last row; max_inertial_number [-] = max I.
    """
    if isinstance(history_rows, (Mapping, History)):
        n = len(_column(history_rows, "q"))
    elif isinstance(history_rows, Sequence):
        n = len(history_rows)
    else:
        raise ValueError("history_rows must be a list of row dicts or a dict of column arrays")
    if n == 0:
        raise ValueError("history_rows is empty: need at least one row for a peak summary")
    q = _column(history_rows, "q")
    phi = _column(history_rows, "phi")
    eps_a = _column(history_rows, "eps_a")
    eps_v = _column(history_rows, "eps_v")
    inertial = _column(history_rows, "inertial_number")
    if np.all(np.isnan(q)):
        raise ValueError("every q in history_rows is NaN: no peak to report")
    i_peak = int(np.nanargmax(q))

    def nanmax(a: np.ndarray) -> float:
        return float(np.nanmax(a)) if np.any(~np.isnan(a)) else math.nan

    return {
        "peak_q": float(q[i_peak]),
        "peak_phi": nanmax(phi),
        "eps_a_at_peak": float(eps_a[i_peak]),
        "max_contraction": nanmax(eps_v),
        "final_eps_v": float(eps_v[-1]),
        "max_inertial_number": nanmax(inertial),
    }
