"""Coefficient of restitution e(v) of the contact laws, and fitting the damping to (v, e) data.

Impact model (§2.1.2): a sphere of (effective) mass ``m`` hits a compliant plate with speed
``v`` and no gravity, ``m zddot = -F(z, zdot)`` with ``z(0) = 0``, ``zdot(0) = v``. Contact ends
when the force is zero and the sphere moves away; from then on its speed is constant, so
``e = -zdot(T) / v`` at any ``T`` after separation.

Step size. The integration runs ``steps_per_contact`` RK4 steps per *elastic* contact time
:func:`elastic_contact_time` (the Hertz time ``2.9432 z_max / v`` for the ``z^{3/2}`` laws,
``pi sqrt(m/K)`` for the linear one), for ``horizon`` contact times. Damping only shortens the
contact of the clamped laws at moderate damping, so the horizon covers it; a run that has not
separated at the end (a strongly damped Hunt–Crossley impact, an overdamped sticky linear one) is
flagged (``separated = False``) and its ``e`` is NaN. The default of 128 steps per contact
time comes from the convergence study in ``experiments/ch2_contact.py`` (``cor_convergence``):
its error in e is ~4e-9 for the new law, ~2e-7 for Hunt–Crossley (whose force behaves like
``(t_end - t)^{3/2}`` at separation, so RK4 converges at order ~2.7 there) and ~3e-7 for the
sticky linear law (its force jumps at z = 0, order ~1 even after the refinement below).

Accuracy measures: the first touch is integrated on a graded grid (geometric refinement towards
``t = 0``), because the new law's force grows like ``t^{1/2}``; and the step in which contact
ends is re-integrated with 32 and then 32 x 32 substeps, because the force has a kink (or, for
the sticky linear law, a jump) there.

Fitting (§2.1.2, Figs 2.6–2.7): :func:`fit_damping` fits ``D_n`` of the new law (or ``lambda``
of Hunt–Crossley) to each data set by least squares on ``e``, with ``K_n`` fixed from the
materials (2.17) and the damping parametrised by its logarithm (so it stays positive); several
data sets are fitted in one vmapped call, by Gauss–Newton iterations applied with optax (the
step in ``log d`` clipped to 0.5, a trust region), each needing one forward-mode pass. The
uncertainty is the Gauss–Newton standard error ``sigma_log = s / sqrt(J^T J)`` with
``J = de/dlog(D)`` and ``s^2`` the residual variance; ``D_sigma = D sigma_log``.

Data files are CSV with ``# key: value`` metadata lines; see :func:`read_cor_csv` and
``data/cor/README.md``.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.scipy.special import gamma

from jaxbal.config import ConfigError
from jaxbal.contact import (
    LAWS,
    Material,
    effective_mass,
    elastic_exponent,
    get_material,
    load_materials,
    normal_force,
    pair_stiffness,
    sphere_mass,
)
from jaxbal.integrate import rk4_step, rollout, rollout_steps

__all__ = [
    "STEPS_PER_CONTACT",
    "HORIZON",
    "elastic_contact_time",
    "Impact",
    "impact",
    "restitution",
    "ramirez_series",
    "hunt_crossley_small_limit",
    "linear_restitution",
    "linear_restitution_clamped",
    "initial_damping_guess",
    "CORData",
    "read_cor_csv",
    "write_cor_csv",
    "FitResult",
    "fit_damping",
    "REQUIRED_META",
    "FIT_STEPS_PER_CONTACT",
    "FIT_CHUNK",
    "ramirez_x",
    "THESIS_CASES",
    "synthetic_dataset",
]

#: RK4 steps per elastic contact time (chosen by the convergence study, see module docstring).
STEPS_PER_CONTACT = 128
#: The fit's steps per contact time: coarser, its error in e (~1e-7) is far below data noise.
FIT_STEPS_PER_CONTACT = 64
#: Integration horizon, in elastic contact times.
HORIZON = 1.5

#: Ramírez, Pöschel, Brilliantov & Schwager, Phys. Rev. E 60, 4465 (1999): series coefficients.
RAMIREZ_C1 = 1.15344
RAMIREZ_C2 = 0.79826


def elastic_contact_time(k, m, v, n: float = 1.5):
    """Duration of an undamped impact ``m zddot = -k z^n`` at speed ``v``.

    ``z_max = ((n+1) m v^2 / (2 k))^{1/(n+1)}`` and
    ``t_c = 2 (z_max / v) sqrt(pi) Gamma(1 + 1/(n+1)) / Gamma(1/2 + 1/(n+1))``; for ``n = 3/2``
    this is Hertz's ``2.9432 z_max / v``, for ``n = 1`` it is ``pi sqrt(m / k)``.
    """
    a = 1.0 / (n + 1.0)
    zmax = ((n + 1.0) * m * v**2 / (2.0 * k)) ** a
    return 2.0 * zmax / v * math.sqrt(math.pi) * gamma(1.0 + a) / gamma(0.5 + a)


class Impact(NamedTuple):
    """Result of :func:`impact` (arrays shaped like ``v``)."""

    e: jax.Array  # coefficient of restitution (NaN where not separated or diverged)
    separated: jax.Array  # contact had ended by the end of the horizon
    v_out: jax.Array  # rebound speed
    z_max: jax.Array  # largest penetration seen (on the saved samples)
    dt: jax.Array  # step size used


def _contact_force(law, clamp, y, k, d):
    return normal_force(law, y[..., 0], y[..., 1], k, d, clamp)


def _graded_steps(steps: int, horizon: float, grade: int, levels: int) -> np.ndarray:
    """Step sizes, in units of the base step ``t_c / steps``, of the graded integration grid.

    The first segment ``[0, a]`` (``a = 2^-levels``) and then the doubling segments
    ``[a 2^j, a 2^(j+1)]`` are each covered by ``grade`` equal steps until the step reaches the
    base step (at ``t = grade``); uniform base steps follow up to ``horizon * steps``.
    """
    a = 2.0 ** (-levels)
    hs = [np.full(grade, a / grade)]
    n_double = levels + int(round(math.log2(grade)))
    for j in range(n_double):
        hs.append(np.full(grade, a * 2.0**j / grade))
    n_uniform = max(int(math.ceil(horizon * steps - grade)), 1)
    hs.append(np.ones(n_uniform))
    return np.concatenate(hs)


def _impact_one(law, clamp, steps, horizon, v, k, d, m, grade, levels, refine):
    n_exp = elastic_exponent(law)
    tc = elastic_contact_time(k, m, v, n_exp)
    dt = tc / steps

    def f(t, y, args):
        kk, dd, mm = args
        force = normal_force(law, y[0], y[1], kk, dd, clamp)
        return jnp.stack([y[1], -force / mm])

    args = (k, d, m)
    y0 = jnp.stack([jnp.zeros_like(v), v])
    # graded start: the force grows like t^(1/2) from first touch (the z^(1/2) of the new law),
    # which limits RK4 to order 1.5 on a uniform grid; refining geometrically towards t = 0
    # removes that error (see the convergence study)
    hs = dt * jnp.asarray(_graded_steps(steps, horizon, grade, levels))
    ts, ys = rollout_steps(f, y0, hs, args=args)    # the graded grid
    diverged = ~jnp.all(jnp.isfinite(ys))
    # the step in which the force drops to zero is re-integrated with `refine` substeps, twice
    # nested (the force has a kink there, or a jump for the sticky linear law)
    in_contact = _contact_force(law, clamp, ys, k, d) != 0
    idx = jnp.arange(ys.shape[0])
    last = jnp.max(jnp.where(in_contact, idx, 0))
    separated = (last < ys.shape[0] - 1) & ~diverged
    i0 = jnp.clip(last, 0, ys.shape[0] - 2)
    y_exit, t_exit, h = ys[i0], ts[i0], hs[i0]
    for _ in range(2):
        h = h / refine
        sub = rollout(f, y_exit, dt=h, n_steps=refine, t0=t_exit, args=args)
        inc = _contact_force(law, clamp, sub.ys, k, d) != 0
        j = jnp.max(jnp.where(inc, jnp.arange(refine + 1), 0))
        y_exit, t_exit = sub.ys[j], sub.ts[j]
    y_end = rk4_step(f, t_exit, y_exit, h, args)
    # fall back to the coarse end state if the refined path had not separated
    use_fine = _contact_force(law, clamp, y_end, k, d) == 0
    y_end = jnp.where(use_fine, y_end, ys[-1])
    vf = y_end[1]
    separated = separated & (vf < 0) & (_contact_force(law, clamp, y_end, k, d) == 0)
    e = jnp.where(separated, -vf / v, jnp.nan)
    return Impact(e=e, separated=separated, v_out=-vf, z_max=jnp.max(ys[:, 0]), dt=dt)


def impact(v, k, d, m, *, law: str = "new", clamp: bool = True,
           steps_per_contact: int = STEPS_PER_CONTACT, horizon: float = HORIZON,
           grade: int = 16, levels: int = 10, refine: int = 32) -> Impact:
    """Simulate normal impacts at speeds ``v`` (any shape; vmapped) and return :class:`Impact`.

    Args:
        v: impact speeds (m/s), > 0.
        k: stiffness (K_n of the new law and of Hunt–Crossley, N/m^{3/2}; K of the linear law,
            N/m). ``k``, ``d`` and ``m`` broadcast against ``v``.
        d: damping (D_n of the new law, N s/m^{3/2}; lambda of Hunt–Crossley, N s/m^{5/2};
            D of the linear law, N s/m).
        m: mass of the sphere (effective mass for two spheres), kg.
        law: static choice, one of :data:`jaxbal.contact.LAWS`.
        clamp: apply the no-sticky-force rule (2.22) (``False``: Kelvin–Voigt-like sticky law).
        steps_per_contact, horizon: see the module docstring.
    """
    if law not in LAWS:
        raise ValueError(f"unknown contact law {law!r} (known: {', '.join(LAWS)})")
    if isinstance(steps_per_contact, bool) or not isinstance(steps_per_contact, int) \
            or steps_per_contact < 1:
        raise ValueError(f"steps_per_contact must be a positive integer, got "
                         f"{steps_per_contact!r}")
    if not (math.isfinite(horizon) and horizon > 0):
        raise ValueError(f"horizon must be a positive finite number, got {horizon!r}")
    v = jnp.asarray(v, dtype=jnp.result_type(float))
    v, k, d, m = jnp.broadcast_arrays(v, jnp.asarray(k, v.dtype), jnp.asarray(d, v.dtype),
                                      jnp.asarray(m, v.dtype))
    shape = v.shape

    def one(vi, ki, di, mi):
        return _impact_one(law, clamp, steps_per_contact, horizon, vi, ki, di, mi,
                           grade, levels, refine)

    res = jax.vmap(one)(v.ravel(), k.ravel(), d.ravel(), m.ravel())
    return jax.tree_util.tree_map(lambda a: a.reshape(shape), res)


def restitution(v, k, d, m, *, law: str = "new", clamp: bool = True,
                steps_per_contact: int = STEPS_PER_CONTACT, horizon: float = HORIZON):
    """Coefficient of restitution e(v) of a law (see :func:`impact`); NaN if not separated."""
    return impact(v, k, d, m, law=law, clamp=clamp, steps_per_contact=steps_per_contact,
                  horizon=horizon).e


# --------------------------------------------------------------------------------------------
# reference formulas
# --------------------------------------------------------------------------------------------


def ramirez_x(v, kn, dn, m):
    """Dimensionless damping ``x = (D_n/K_n) (K_n/m)^{2/5} v^{1/5}`` of the new law."""
    return (dn / kn) * (kn / m) ** 0.4 * v**0.2


def ramirez_series(v, kn, dn, m):
    """``e ≈ 1 - 1.15344 x + 0.79826 x^2`` (Ramírez et al. 1999) for the new law (2.16)."""
    x = ramirez_x(v, kn, dn, m)
    return 1.0 - RAMIREZ_C1 * x + RAMIREZ_C2 * x**2


def hunt_crossley_small_limit(v, k, lam):
    """``e ≈ 1 - (2/3)(lambda/K) v`` for small ``lambda v / K`` (Hunt & Crossley 1975)."""
    return 1.0 - (2.0 / 3.0) * (lam / k) * v


def linear_restitution(k, d, m):
    """Closed form of the sticky linear (Kelvin–Voigt) law: ``exp(-zeta pi / sqrt(1-zeta^2))``.

    ``zeta = d / (2 sqrt(k m)) < 1``; contact ends when ``z`` returns to zero.
    """
    zeta = d / (2.0 * jnp.sqrt(k * m))
    return jnp.exp(-zeta * jnp.pi / jnp.sqrt(1.0 - zeta**2))


def linear_restitution_clamped(k, d, m):
    """Closed form of the linear law with the no-sticky rule (contact ends when F = 0).

    The force vanishes when ``zddot = 0``, at ``omega_d t* = pi - atan(2 zeta s / (1 - 2 zeta^2))``
    with ``s = sqrt(1 - zeta^2)`` (the branch of atan in (0, pi)), giving
    ``e = exp(-zeta omega_n t*)`` — valid for ``zeta < 1`` (Schwager & Pöschel, PRE 2007).
    """
    zeta = d / (2.0 * jnp.sqrt(k * m))
    s = jnp.sqrt(1.0 - zeta**2)
    phase = jnp.pi - jnp.arctan2(2.0 * zeta * s, 1.0 - 2.0 * zeta**2)
    return jnp.exp(-zeta / s * phase)


def initial_damping_guess(law: str, v, e, k, m):
    """Damping from the first-order small-damping formulas, a starting point for the fit."""
    v, e = np.asarray(v, float), np.asarray(e, float)
    loss = np.clip(1.0 - e, 1e-4, None)
    if law == "new":
        d = loss / RAMIREZ_C1 * k / ((k / m) ** 0.4 * v**0.2)
    elif law == "hunt-crossley":
        # the smallest estimate (from the fastest impacts) keeps the start away from the
        # strongly damped regime lambda v > K, where the no-sticky rule caps the rebound at K/lambda
        return float(np.min(1.5 * k * loss / v))
    else:
        raise ValueError(f"fitting supports the laws 'new' and 'hunt-crossley', not {law!r}")
    return float(np.median(d))


# --------------------------------------------------------------------------------------------
# data files
# --------------------------------------------------------------------------------------------

#: Metadata keys every COR data file must have.
REQUIRED_META = ("name", "source", "sphere", "plate", "radius_sphere", "radius_plate")
_OPTIONAL_META = ("mass", "kn", "mass_plate", "notes", "synthetic")


@dataclass
class CORData:
    """One (v, e) data set with the metadata that fixes K_n and the mass.

    ``kn`` and ``mass`` are computed from the materials (2.17)–(2.18), (2.21) unless the file
    gives them explicitly (``# kn:``, ``# mass:``).
    """

    name: str
    v: np.ndarray
    e: np.ndarray
    meta: dict[str, str]
    kn: float
    mass: float
    path: str = ""
    extra: dict = field(default_factory=dict)


def _parse_float(text: str, where: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise ConfigError(f"{where}: not a number: {text!r}") from None
    return x


def read_cor_csv(path: str | Path, materials: Mapping[str, Material] | None = None) -> CORData:
    """Read a restitution data file.

    Format (``data/cor/README.md``): leading ``# key: value`` lines give the metadata
    (:data:`REQUIRED_META`; ``radius_plate`` is ``inf`` for a flat plate; optional ``mass``,
    ``mass_plate``, ``kn``); then a header row naming the columns ``v`` (impact speed, m/s) and
    ``e`` (coefficient of restitution), in any order, other columns ignored; then one row per
    measurement.

    Raises:
        ConfigError: naming the file, and the row (1-based line number in the file) and column of
            a missing column, an empty or non-numeric cell, ``v <= 0`` or ``e`` outside (0, 1];
            unknown material names list the known ones. A material name is looked up only
            where a value is computed from it (``kn``, ``mass``, ``mass_plate`` not given).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    meta: dict[str, str] = {}
    lines = text.splitlines()
    body_start = 0
    for i, line in enumerate(lines):
        s = line.strip()
        if s.startswith("#"):
            key, sep, val = s[1:].partition(":")
            if sep:
                meta[key.strip().lower()] = val.strip()
            body_start = i + 1
            continue
        if not s:
            body_start = i + 1
            continue
        break
    missing = [k for k in REQUIRED_META if not meta.get(k)]
    if missing:
        raise ConfigError(f"{p}: missing metadata line(s) "
                          + ", ".join(f"'# {k}: ...'" for k in missing))
    rows = list(csv.reader(io.StringIO("\n".join(lines[body_start:]))))
    if not rows:
        raise ConfigError(f"{p}: no header row (expected columns 'v,e')")
    header = [h.strip().lower() for h in rows[0]]
    header_line = body_start + 1
    for col in ("v", "e"):
        if col not in header:
            raise ConfigError(f"{p}: line {header_line} (header): missing column '{col}' "
                              f"(columns found: {', '.join(rows[0]) or 'none'})")
    iv, ie = header.index("v"), header.index("e")
    vs, es = [], []
    for j, row in enumerate(rows[1:]):
        line_no = header_line + 1 + j
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        for col, idx in (("v", iv), ("e", ie)):
            if idx >= len(row) or not row[idx].strip():
                raise ConfigError(f"{p}: row {line_no}, column '{col}': empty cell")
        where_v = f"{p}: row {line_no}, column 'v'"
        where_e = f"{p}: row {line_no}, column 'e'"
        v = _parse_float(row[iv].strip(), where_v)
        e = _parse_float(row[ie].strip(), where_e)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{where_v}: impact speed must be positive, got {row[iv].strip()}")
        if not (math.isfinite(e) and 0 < e <= 1):
            raise ConfigError(f"{where_e}: coefficient of restitution must lie in (0, 1], "
                              f"got {row[ie].strip()}")
        vs.append(v)
        es.append(e)
    if len(vs) < 2:
        raise ConfigError(f"{p}: needs at least 2 data rows, found {len(vs)}")
    r1 = _parse_float(meta["radius_sphere"], f"{p}: metadata 'radius_sphere'")
    r2 = _parse_float(meta["radius_plate"], f"{p}: metadata 'radius_plate'")
    if not (r1 > 0 and math.isfinite(r1)):
        raise ConfigError(f"{p}: metadata 'radius_sphere' must be a positive finite number, "
                          f"got {meta['radius_sphere']}")
    if not r2 > 0:  # NaN included
        raise ConfigError(f"{p}: metadata 'radius_plate' must be positive (use 'inf' for a "
                          f"plate), got {meta['radius_plate']}")
    # A material is looked up only where a value is computed from it: K_n (2.17)-(2.18), (2.21)
    # without '# kn:', the sphere's mass without '# mass:', a second sphere's mass without
    # '# mass_plate:'. With those given, 'sphere' and 'plate' are descriptive names.
    need_sphere = not meta.get("kn") or not meta.get("mass")
    need_plate = not meta.get("kn") or (math.isfinite(r2) and not meta.get("mass_plate"))
    mats: Mapping[str, Material] = {}
    if need_sphere or need_plate:
        mats = load_materials() if materials is None else materials
    try:
        sphere = get_material(meta["sphere"], mats) if need_sphere else None
        plate = get_material(meta["plate"], mats) if need_plate else None
    except ConfigError as exc:
        raise ConfigError(f"{p}: metadata 'sphere'/'plate': {exc}") from None
    try:  # values derived from the radii: an absurd radius overflows them
        if meta.get("kn"):
            kn = _parse_float(meta["kn"], f"{p}: metadata 'kn'")
        else:
            kn = pair_stiffness(sphere, plate, r1, r2)
        if meta.get("mass"):
            m1 = _parse_float(meta["mass"], f"{p}: metadata 'mass'")
        else:
            m1 = sphere_mass(sphere, r1)
        if meta.get("mass_plate"):
            m2 = _parse_float(meta["mass_plate"], f"{p}: metadata 'mass_plate'")
        else:
            m2 = math.inf if math.isinf(r2) else sphere_mass(plate, r2)
    except (OverflowError, ZeroDivisionError):
        raise ConfigError(f"{p}: metadata 'radius_sphere' = {meta['radius_sphere']}, "
                          f"'radius_plate' = {meta['radius_plate']}: the stiffness or mass they "
                          "give is out of range") from None
    # mass_plate may be inf (an immovable plate); the others must be finite. A derived value
    # (kn from the materials and radii) is checked too: a radius can overflow the stiffness.
    for key, val in (("kn", kn), ("mass", m1), ("mass_plate", m2)):
        if not val > 0 or (key != "mass_plate" and not math.isfinite(val)):
            what = "positive" if key == "mass_plate" else "a positive finite number"
            raise ConfigError(f"{p}: metadata '{key}' must be {what}, got {val}")
    mass = effective_mass(m1, m2)
    if not (math.isfinite(mass) and mass > 0):
        raise ConfigError(f"{p}: metadata 'mass', 'mass_plate': effective mass {mass} is not a "
                          "positive finite number")
    return CORData(name=meta["name"], v=np.array(vs), e=np.array(es), meta=meta, kn=kn,
                   mass=mass, path=str(p))


def write_cor_csv(path: str | Path, v, e, meta: Mapping[str, object]) -> Path:
    """Write a data file in the format read by :func:`read_cor_csv`."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"# {k}: {val}" for k, val in meta.items()]
    lines.append("v,e")
    lines += [f"{vi:.6g},{ei:.6f}" for vi, ei in zip(np.asarray(v), np.asarray(e), strict=True)]
    p.write_text("\n".join(lines) + "\n")
    return p


# --------------------------------------------------------------------------------------------
# fitting
# --------------------------------------------------------------------------------------------


class FitResult(NamedTuple):
    """Fit of one data set with one law."""

    name: str
    law: str
    d: float  # fitted damping (D_n, or lambda of Hunt–Crossley)
    d_sigma: float  # Gauss–Newton standard error of d
    rms: float  # RMS residual in e
    n: int  # number of data points
    kn: float
    mass: float
    converged: bool  # optimiser met its gradient tolerance and all impacts separated
    grad_norm: float  # |d loss / d log d| at the end


#: Data points per block of the fit: the impacts of one block are simulated together, so the
#: fit's memory grows with this number, not with the length of the data file.
FIT_CHUNK = 512


def _fit_batch(law, steps, v, e, w, k, m, logd0, n_iter, tol):
    """vmapped over data sets: v, e, w (mask) are (n_sets, n_blocks, block); k, m, logd0 are
    (n_sets,). Each Gauss–Newton iteration scans the blocks, accumulating the sums it needs."""

    def model(logd, vv, kk, mm):
        res = impact(vv, kk, jnp.exp(logd), mm, law=law, steps_per_contact=steps)
        # a run that has not separated within the horizon (no rebound) counts as e = 0
        return jnp.where(res.separated, res.e, 0.0)

    def one(vv, ee, ww, kk, mm, l0):
        n = jnp.sum(ww)

        def sums(logd):
            """sum r J, sum J^2, sum r^2 over the data (r: residuals, J = dr/dlog d)."""

            def block(acc, blk):
                vb, eb, wb = blk
                # one forward-mode pass gives the residuals and their derivative in log d
                ef, jac = jax.jvp(lambda ld: model(ld, jnp.where(wb > 0, vb, 1.0), kk, mm),
                                  (logd,), (jnp.ones_like(logd),))
                r = jnp.where(wb > 0, ef - eb, 0.0)
                jac = jnp.where(wb > 0, jac, 0.0)
                return (acc[0] + jnp.sum(r * jac), acc[1] + jnp.sum(jac**2),
                        acc[2] + jnp.sum(r**2)), None

            z = jnp.zeros_like(logd)
            acc, _ = jax.lax.scan(block, (z, z, z), (vv, ee, ww))
            return acc

        # Gauss-Newton on the loss sum(r^2)/n: the gradient 2 J^T r / n is preconditioned by the
        # Gauss-Newton curvature 2 J^T J / n, and optax clips the step to a trust region
        opt = optax.chain(optax.clip(0.5), optax.scale(-1.0))

        def body(carry, _):
            logd, state = carry
            rj, jj, _ = sums(logd)
            direction = rj / jnp.maximum(jj, 1e-300)
            updates, state = opt.update(direction, state, logd)
            return (optax.apply_updates(logd, updates), state), None

        (logd, _), _ = jax.lax.scan(body, (l0, opt.init(l0)), None, length=n_iter)
        rj, jj, rss = sums(logd)
        g = 2.0 * rj / n
        s2 = rss / jnp.maximum(n - 1.0, 1.0)
        sig_log = jnp.sqrt(s2 / jj)
        ok = (jnp.abs(g) < tol) & jnp.isfinite(logd)
        return logd, sig_log, jnp.sqrt(rss / n), ok, jnp.abs(g)

    return jax.vmap(one)(v, e, w, k, m, logd0)


_fit_batch_jit = jax.jit(_fit_batch, static_argnums=(0, 1, 8))


def fit_damping(datasets: Sequence[CORData], law: str = "new", *,
                steps_per_contact: int = FIT_STEPS_PER_CONTACT, n_iter: int = 15,
                tol: float = 1e-8) -> list[FitResult]:
    """Least-squares fit of the damping of ``law`` to each data set, in one vmapped call.

    ``K_n`` (and the mass) of each set are fixed from its metadata; only ``log d`` is fitted,
    starting from :func:`initial_damping_guess`, with ``n_iter`` Gauss–Newton iterations whose
    steps are applied through an optax transformation (clipped to 0.5 in ``log d``). Data sets of
    different lengths are padded and masked. A speed at which the model does not rebound counts
    as ``e = 0``. ``converged`` means ``|d loss / d log d| < tol`` at the end. The data are
    simulated in blocks of :data:`FIT_CHUNK` points, so memory does not grow with the file.
    """
    if law not in ("new", "hunt-crossley"):
        raise ValueError(f"fitting supports the laws 'new' and 'hunt-crossley', not {law!r}")
    if not datasets:
        raise ValueError("no data sets to fit")
    n_max = max(len(ds.v) for ds in datasets)
    block = min(FIT_CHUNK, n_max)
    n_blocks = math.ceil(n_max / block)
    shape = (len(datasets), n_blocks * block)
    v, e, w = np.ones(shape), np.ones(shape), np.zeros(shape)
    for i, ds in enumerate(datasets):
        n = len(ds.v)
        v[i, :n], e[i, :n], w[i, :n] = ds.v, ds.e, 1.0
    v, e, w = (a.reshape(len(datasets), n_blocks, block) for a in (v, e, w))
    k = np.array([ds.kn for ds in datasets])
    m = np.array([ds.mass for ds in datasets])
    l0 = np.log([initial_damping_guess(law, ds.v, ds.e, ds.kn, ds.mass) for ds in datasets])
    logd, sig, rms, ok, g = _fit_batch_jit(law, steps_per_contact, jnp.asarray(v),
                                           jnp.asarray(e), jnp.asarray(w), jnp.asarray(k),
                                           jnp.asarray(m), jnp.asarray(l0), n_iter, tol)
    out = []
    for i, ds in enumerate(datasets):
        d = float(np.exp(logd[i]))
        out.append(FitResult(name=ds.name, law=law, d=d, d_sigma=d * float(sig[i]),
                             rms=float(rms[i]), n=len(ds.v), kn=ds.kn, mass=ds.mass,
                             converged=bool(ok[i]), grad_norm=float(g[i])))
    return out


# --------------------------------------------------------------------------------------------
# synthetic data
# --------------------------------------------------------------------------------------------

#: The six material pairs of Fig. 2.6 (A)–(F): (label, sphere, plate, R_sphere, R_plate).
THESIS_CASES = (
    ("A", "brass", "brass", 0.015, 0.015),
    ("B", "steel", "cast iron", 0.0127, math.inf),
    ("C", "cork", "cork", 0.0166, 0.0166),
    ("D", "steel", "cork", 0.0165, math.inf),
    ("E", "steel", "brass", 0.0127, math.inf),
    ("F", "steel", "cork", 0.0127, math.inf),
)


def synthetic_dataset(label: str, sphere: str, plate: str, r_sphere: float, r_plate: float, *,
                      x_ref: float = 0.25, dn: float | None = None, noise: float = 0.005,
                      n: int = 60, v_min: float = 0.05, v_max: float = 5.0, seed: int = 0,
                      materials: Mapping[str, Material] | None = None):
    """Generate a *synthetic* (v, e) data set from the new law with a known ``D_n``.

    ``K_n`` and the mass come from the materials; ``D_n`` is ``dn`` if given, else the value with
    ``x = (D_n/K_n)(K_n/m)^{2/5} (1 m/s)^{1/5} = x_ref``. Gaussian noise of standard deviation
    ``noise`` is added to ``e`` at ``n`` log-spaced speeds; values are clipped into (0, 1] (the
    number clipped is returned in the metadata). Returns ``(v, e, meta)``.
    """
    mats = load_materials() if materials is None else materials
    m1, m2 = get_material(sphere, mats), get_material(plate, mats)
    kn = pair_stiffness(m1, m2, r_sphere, r_plate)
    mass = effective_mass(sphere_mass(m1, r_sphere),
                          math.inf if math.isinf(r_plate) else sphere_mass(m2, r_plate))
    if dn is None:
        dn = x_ref * kn / (kn / mass) ** 0.4
    v = np.geomspace(v_min, v_max, n)
    e_true = np.asarray(jax.jit(lambda vv: restitution(vv, kn, dn, mass, law="new"))(v))
    rng = np.random.default_rng(seed)
    e = e_true + noise * rng.standard_normal(n)
    clipped = int(np.sum((e > 1.0) | (e <= 0.0)))
    e = np.clip(e, 1e-6, 1.0)
    meta = {
        "name": f"synthetic-{label}-{sphere}-{plate}".replace(" ", "_"),
        "source": (f"SYNTHETIC (not measured): new law (2.16) with D_n = {dn:.6g}, "
                   f"K_n = {kn:.6g} from jaxbal/configs/materials.toml, Gaussian noise sd {noise} on e, "
                   f"seed {seed}; generated by scripts/make_synthetic_cor.py"),
        "synthetic": "true",
        "sphere": sphere,
        "plate": plate,
        "radius_sphere": f"{r_sphere:g}",
        "radius_plate": "inf" if math.isinf(r_plate) else f"{r_plate:g}",
        "dn_true": f"{dn:.10g}",
        "noise_sd": f"{noise}",
        "clipped": f"{clipped}",
        "notes": f"thesis Fig. 2.6 case ({label}) geometry and materials; the values are synthetic",
    }
    return v, e, meta
