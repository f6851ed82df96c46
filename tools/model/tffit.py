"""Transfer-function fit from frequency-response points, in the spirit of MATLAB's invfreqs.

Model H(s) = B(s) / A(s), B of degree ``nb``, A monic of degree ``na`` (invfreqs' a(1) = 1).

1. Levy (1959): minimise sum_k w_k |B(s_k) - H_k A(s_k)|^2, linear in the coefficients.
2. Sanathanan-Koerner (1963): repeat step 1 with w_k / |A_prev(s_k)|^2, so the linearised error
   approaches the true output error B/A - H.
3. Gauss-Newton on the relative output error (B/A - H)/H, which is what dB and degrees measure.

Frequencies are scaled by the highest one while solving so the columns stay of comparable size.

The section-3 drive (``drive_emulator.zhao``) has nb = 1, na = 3 and, normalised to a monic
denominator, five coefficients that depend on the physics through four groups:

    alpha_ratio = a0 / b0                = alpha_T / c_cmd
    drive_gain  = b0 / (c Kiv) = b1/(c Kpv) = Kpi K_T / (J' L)        [rad/(V s^3)]
    emf_gain    = a1 - alpha_ratio * b1  = K_E K_T / (J' L)             [1/s^2]
    elec_pole   = a2                     = (R + Kpi Kii) / L            [1/s]

``groups()`` computes them (Kpv, Kiv and the command scale c are drive settings the user knows),
``physical_values()`` solves the group equations for the parameters the datasheet does not give.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tools.model import IdentError

__all__ = ["TfFit", "fit_tf", "freqresp", "fit_errors", "ParameterGroups", "groups",
           "Datasheet", "PhysicalValues", "physical_values", "true_groups"]


@dataclass(frozen=True)
class TfFit:
    num: tuple[float, ...]       # highest power first
    den: tuple[float, ...]       # highest power first, den[0] == 1
    sk_iterations: int
    gn_iterations: int
    rel_rms_error: float         # rms of |B/A - H| / |H| over the points


def freqresp(num, den, freq_hz) -> np.ndarray:
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    return np.polyval(np.asarray(num, float), s) / np.polyval(np.asarray(den, float), s)


def fit_errors(h_ref: np.ndarray, h_fit: np.ndarray) -> tuple[float, float]:
    """(max |amplitude error| in dB, max |phase error| in degrees) of h_fit against h_ref."""
    amp = 20.0 * np.log10(np.abs(h_fit) / np.abs(h_ref))
    ph = np.degrees(np.angle(h_fit / h_ref))
    return float(np.max(np.abs(amp))), float(np.max(np.abs(ph)))


def _levy(s: np.ndarray, h: np.ndarray, w: np.ndarray, nb: int,
          na: int) -> tuple[np.ndarray, np.ndarray]:
    cols = []
    for j in range(nb + 1):
        cols.append(s ** j)
    for j in range(na):
        cols.append(-h * s ** j)
    m = np.stack(cols, axis=1) * w[:, None]
    rhs = h * s ** na * w
    mr = np.vstack([m.real, m.imag])
    rr = np.concatenate([rhs.real, rhs.imag])
    scale = np.linalg.norm(mr, axis=0)
    scale[scale == 0] = 1.0
    x, *_ = np.linalg.lstsq(mr / scale, rr, rcond=None)
    x = x / scale
    b = x[: nb + 1][::-1]                          # highest power first
    a = np.concatenate([[1.0], x[nb + 1:][::-1]])
    return b, a


def _gauss_newton(s, h, b, a, nb, na, iterations):
    """Minimise sum |(B/A - H)/H|^2 over b and a[1:], damped (step halving)."""
    def resid(bb, aa):
        e = (np.polyval(bb, s) / np.polyval(aa, s) - h) / h
        return np.concatenate([e.real, e.imag])

    r = resid(b, a)
    cost = float(r @ r)
    done = 0
    for _ in range(iterations):
        bs = np.polyval(b, s)
        as_ = np.polyval(a, s)
        cols = []
        for j in range(nb, -1, -1):          # d/db_j (highest first)
            cols.append(s ** j / as_ / h)
        for j in range(na - 1, -1, -1):      # d/da_j for a[1:], highest first
            cols.append(-bs * s ** j / as_ ** 2 / h)
        jc = np.stack(cols, axis=1)
        jr = np.vstack([jc.real, jc.imag])
        scale = np.linalg.norm(jr, axis=0)
        scale[scale == 0] = 1.0
        dx, *_ = np.linalg.lstsq(jr / scale, -r, rcond=None)
        dx = dx / scale
        step = 1.0
        improved = False
        for _h in range(20):
            nb_ = b + step * dx[: nb + 1]
            na_ = np.concatenate([[1.0], a[1:] + step * dx[nb + 1:]])
            rn = resid(nb_, na_)
            cn = float(rn @ rn)
            if cn < cost:
                b, a, r, improved = nb_, na_, rn, True
                rel = (cost - cn) / max(cost, 1e-300)
                cost = cn
                break
            step *= 0.5
        done += 1
        if not improved or rel < 1e-12:
            break
    return b, a, done


def fit_tf(freq_hz: np.ndarray, h: np.ndarray, nb: int = 1, na: int = 3,
           sk_iterations: int = 20, gn_iterations: int = 30) -> TfFit:
    """Fit H(s) = B/A (A monic) to the complex response ``h`` at ``freq_hz``."""
    f = np.asarray(freq_hz, dtype=float)
    hh = np.asarray(h, dtype=complex)
    if f.shape != hh.shape or f.ndim != 1:
        raise IdentError("frequencies and responses must be 1-D arrays of the same length")
    if f.size * 2 < nb + 1 + na:
        raise IdentError(f"{f.size} frequency points cannot determine {nb + 1 + na} coefficients")
    if not (np.all(np.isfinite(f)) and np.all(f > 0) and np.all(np.isfinite(hh)) and np.all(hh != 0)):
        raise IdentError("frequency points must be finite, positive and non-zero")
    w0 = 2.0 * np.pi * float(np.max(f))
    s = 2j * np.pi * f / w0                     # scaled Laplace variable
    base_w = 1.0 / np.abs(hh)                    # relative error weighting
    b, a = _levy(s, hh, base_w, nb, na)
    it = 0
    for it in range(1, sk_iterations + 1):
        w = base_w / np.abs(np.polyval(a, s))
        b_new, a_new = _levy(s, hh, w, nb, na)
        change = np.max(np.abs(np.concatenate([b_new - b, a_new - a]))) / max(
            1e-300, np.max(np.abs(np.concatenate([b_new, a_new]))))
        b, a = b_new, a_new
        if change < 1e-10:
            break
    b, a, gn = _gauss_newton(s, hh, b, a, nb, na, gn_iterations)
    # unscale: coefficient of s'^k = s^k / w0^k, then multiply through by w0^na (monic in s)
    bk = np.array([b[i] * w0 ** (na - (nb - i)) for i in range(nb + 1)])
    ak = np.array([a[i] * w0 ** i for i in range(na + 1)])
    e = (freqresp(bk, ak, f) - hh) / hh
    return TfFit(num=tuple(float(x) for x in bk), den=tuple(float(x) for x in ak),
                 sk_iterations=it, gn_iterations=gn,
                 rel_rms_error=float(np.sqrt(np.mean(np.abs(e) ** 2))))


# ---- identifiable groups of the section-3 drive ----------------------------------------------

@dataclass(frozen=True, slots=True)
class ParameterGroups:
    """The four physical groups a (nb=1, na=3) fit determines; units in the names."""

    alpha_ratio: float                 # alpha_T / c_cmd [-]
    drive_gain_per_v_s3: float         # Kpi K_T / (J' L)  [rad/(V s^3)]
    drive_gain_mismatch: float         # relative difference of the b1- and b0-based estimates
    emf_gain_per_s2: float             # K_E K_T / (J' L)  [1/s^2]
    elec_pole_per_s: float             # (R + Kpi Kii) / L [1/s]


def groups(fit: TfFit, speed_gain_kpv: float, speed_integral_kiv: float,
           command_v_per_radps: float) -> ParameterGroups:
    """The groups from a fit of omega / vel_cmd, given the user's drive settings."""
    if len(fit.num) != 2 or len(fit.den) != 4:
        raise IdentError("the parameter groups need a fit with nb = 1 and na = 3")
    b1, b0 = fit.num
    _, a2, a1, a0 = fit.den
    c = command_v_per_radps
    if b0 == 0 or speed_integral_kiv <= 0 or speed_gain_kpv <= 0 or c <= 0:
        raise IdentError("Kpv, Kiv and the command scale must be > 0 to separate the groups")
    ratio = a0 / b0
    g_from_b0 = b0 / (c * speed_integral_kiv)
    g_from_b1 = b1 / (c * speed_gain_kpv)
    g = 0.5 * (g_from_b0 + g_from_b1)
    return ParameterGroups(
        alpha_ratio=float(ratio),
        drive_gain_per_v_s3=float(g),
        drive_gain_mismatch=float(abs(g_from_b1 - g_from_b0) / abs(g)),
        emf_gain_per_s2=float(a1 - ratio * b1),
        elec_pole_per_s=float(a2),
    )


def true_groups(p) -> ParameterGroups:
    """The groups computed from a ``drive_emulator.zhao.ZhaoParams`` (the truth, for checks)."""
    jl = p.rotor_inertia_kgm2 * p.stator_inductance_h
    return ParameterGroups(
        alpha_ratio=p.speed_feedback_v_s_per_rad / p.command_v_per_radps,
        drive_gain_per_v_s3=p.current_gain_kpi * p.torque_constant_nm_per_a / jl,
        drive_gain_mismatch=0.0,
        emf_gain_per_s2=p.back_emf_v_s_per_rad * p.torque_constant_nm_per_a / jl,
        elec_pole_per_s=(p.stator_resistance_ohm + p.current_gain_kpi * p.current_feedback_v_per_a)
        / p.stator_inductance_h,
    )


@dataclass(frozen=True, slots=True)
class Datasheet:
    """Physical values the user knows (None = unknown); names as in ZhaoParams."""

    current_gain_kpi: float | None = None
    torque_constant_nm_per_a: float | None = None
    current_feedback_v_per_a: float | None = None
    stator_resistance_ohm: float | None = None
    stator_inductance_h: float | None = None
    back_emf_v_s_per_rad: float | None = None
    rotor_inertia_kgm2: float | None = None
    speed_feedback_v_s_per_rad: float | None = None


@dataclass(frozen=True)
class PhysicalValues:
    values: Datasheet                      # known and solved values (None = still unknown)
    solved: tuple[str, ...]                # names solved from the groups
    unresolved: tuple[str, ...]            # names neither given nor determinable
    consistency: tuple[tuple[str, float], ...]   # (equation, relative residual), over-determined


def physical_values(g: ParameterGroups, datasheet: Datasheet,
                    command_v_per_radps: float) -> PhysicalValues:
    """Solve the four group equations for the parameters the datasheet leaves unknown.

    Equations: alpha_T = c * alpha_ratio; Kpi K_T = drive_gain J' L; K_E K_T = emf_gain J' L;
    R + Kpi Kii = elec_pole L. Each pass solves every equation with exactly one unknown; an
    equation with none left is a consistency check (its relative residual is reported).
    """
    v = {f.name: getattr(datasheet, f.name) for f in dataclasses.fields(datasheet)}
    for name, val in v.items():
        if val is not None and not (math.isfinite(val) and val > 0):
            raise IdentError(f"datasheet value {name} must be > 0, got {val}")
    kpi, kt, kii, r, ll, ke, j, at = ("current_gain_kpi", "torque_constant_nm_per_a",
                                      "current_feedback_v_per_a", "stator_resistance_ohm",
                                      "stator_inductance_h", "back_emf_v_s_per_rad",
                                      "rotor_inertia_kgm2", "speed_feedback_v_s_per_rad")

    def mono(num_names, den_names, group):
        """sol for equation prod(num) = group * prod(den)."""
        return ("mono", num_names, den_names, group)

    eqs = {
        "alpha": mono((at,), (), command_v_per_radps * g.alpha_ratio),
        "drive": mono((kpi, kt), (j, ll), g.drive_gain_per_v_s3),
        "emf": mono((ke, kt), (j, ll), g.emf_gain_per_s2),
        "elec": ("elec",),
    }
    solved: list[str] = []
    consistency: list[tuple[str, float]] = []
    pending = dict(eqs)
    progress = True
    while progress and pending:
        progress = False
        for key in list(pending):
            eq = pending[key]
            names = (r, kpi, kii, ll) if eq[0] == "elec" else eq[1] + eq[2]
            unknown = [n for n in names if v[n] is None]
            if len(unknown) > 1:
                continue
            del pending[key]
            progress = True
            if eq[0] == "mono":
                _, num_n, den_n, grp = eq
                lhs = math.prod(v[n] for n in num_n if v[n] is not None)
                rhs = grp * math.prod(v[n] for n in den_n if v[n] is not None)
                if not unknown:
                    consistency.append((key, abs(lhs - rhs) / abs(rhs)))
                    continue
                u = unknown[0]
                v[u] = rhs / lhs if u in num_n else lhs / rhs
            else:
                pole = g.elec_pole_per_s
                if not unknown:
                    lhs = v[r] + v[kpi] * v[kii]
                    consistency.append((key, abs(lhs - pole * v[ll]) / abs(pole * v[ll])))
                    continue
                u = unknown[0]
                if u == ll:
                    v[u] = (v[r] + v[kpi] * v[kii]) / pole
                elif u == r:
                    v[u] = pole * v[ll] - v[kpi] * v[kii]
                elif u == kpi:
                    v[u] = (pole * v[ll] - v[r]) / v[kii]
                else:
                    v[u] = (pole * v[ll] - v[r]) / v[kpi]
            solved.append(u)
    unresolved = tuple(n for n, val in v.items() if val is None)
    return PhysicalValues(values=Datasheet(**v), solved=tuple(solved), unresolved=unresolved,
                          consistency=tuple(consistency))
