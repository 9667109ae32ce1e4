"""Position level: the CLF-QP in closed form, gravity included (math.md, "Position level").

With f the net force (m p̈ = f) and the thrust vector T = f + m g e_y::

    e_x = p − p_d,  e_v = v − v_d
    V̂  = ½ m|e_v|² + ½ k1|e_x|² + ε1 e_x·e_v
    V̂̇ + η1 V̂ ≤ 0  ⇔  a·f ≤ c0,   a = e_v + (ε1/m) e_x,
    c0 = (m e_v + ε1 e_x)·p̈_d − k1 e_x·e_v − ε1|e_v|² − η1 V̂

``min ½ fᵀQf s.t. a·f ≤ c0`` (Q diagonal) is solved exactly: f* = 0 if c0 ≥ 0, else
f* = (c0 / aᵀQ⁻¹a) Q⁻¹a. The ``feedforward`` objective ½(f − f_ff)ᵀQ(f − f_ff) with f_ff = m p̈_d shifts
the same projection to f_ff. Then F_c = max(T·q, 0) (or max(T·q, s|T|): thrust kept for moment authority,
``min_thrust_share``) and θ_c = atan2(T_x, T_y), with a tilt guard.

θ̇_c analytic (when the vehicle's actual acceleration p̈ is given): differentiate the closed form along the
motion, with ė_x = e_v, ė_v = p̈ − p̈_d and the reference's jerk; θ̇_c = (T_y Ṫ_x − T_x Ṫ_y)/|T|², Ṫ = ḟ*.
On the branch f* = f0 it is ḟ0; where the tilt guard holds θ_c at its limit it is 0.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from companion.control.reference import RefSample
from companion.control.settings import PositionGains
from companion.model.params import ModelParams


class PositionResult(NamedTuple):
    force_n: tuple[float, float]  # f* (net force)
    thrust_vec_n: tuple[float, float]  # T = f* + m g e_y (after the tilt guard)
    thrust_cmd_n: float  # F_c = max(T·q, 0)
    theta_c_rad: float  # atan2(T_x, T_y), limited to ±max_tilt_rad
    tilt_clipped: bool  # the guard changed θ_c (too much tilt or T_y ≤ 0)
    clf_value: float  # V̂
    constraint_active: bool  # c0 < 0: the CLF condition shaped f*
    error_m: tuple[float, float]  # e_x
    theta_c_rate_rad_s: float = math.nan  # analytic θ̇_c (NaN unless accel_m_s2 was given)
    barrier_filtered: bool = False  # the position level's barrier rows changed f* (filter_position_force)


def _tilt_guard(tx: float, ty: float, theta_c: float, lim: float) -> tuple[float, float, float, bool]:
    """(T_x, T_y, θ_c, clipped) for the thrust vector T with θ_c = atan2(T_x, T_y): never ask the vehicle to
    invert or tilt past ``lim``; hold the requested direction's side at the limit and keep |T| (a shorter T
    would fall faster)."""
    if theta_c > lim or theta_c < -lim or ty <= 0.0:
        mag = math.hypot(tx, ty)
        theta_c = math.copysign(lim, tx if tx != 0.0 else 1.0)
        return mag * math.sin(theta_c), mag * math.cos(theta_c), theta_c, True
    return tx, ty, theta_c, False


def _thrust_along_axis(tx: float, ty: float, sin_th: float, cos_th: float, share: float) -> float:
    """F_c = max(T·q, share·|T|) with q = (sin θ, cos θ) the thrust axis: T's component along the axis, but never
    less than ``share`` of |T|. T·q = |T| cos(θ − θ_c), so the floor binds only when the vehicle is more than
    acos(share) off θ_c (60° at 0.5); there the paper's max(T·q, 0) would cut the thrust toward 0, and a
    multirotor at zero thrust has no moment to turn back (docs/sitl-px4.md, finding 5). share 0: the paper."""
    f_c = tx * sin_th + ty * cos_th
    if share > 0.0:
        floor = share * math.hypot(tx, ty)
        if f_c < floor:
            return floor
    if f_c < 0.0:
        return 0.0
    return f_c


# Long (about 100 lines) on purpose: the position level's closed-form QP on plain floats, run every control step;
# it reads top to bottom as math.md writes it (V, the CLF row, f*, θ_c, the tilt clip, θ̇_c), and helpers
# would cost a call and a tuple each on the controller's hot path.
def solve_position_qp(
    px: float, py: float, vx: float, vy: float, sin_th: float, cos_th: float,
    ref: RefSample, gains: PositionGains, model: ModelParams, accel_m_s2: tuple[float, float] | None = None,
) -> PositionResult:
    """``accel_m_s2``: the vehicle's actual acceleration p̈ now (e.g. from the thrust being applied); given,
    the result carries the analytic θ̇_c."""
    m = model.mass_kg
    k1 = gains.k1
    e1 = gains.eps1
    xd, yd = ref.position_m
    vxd, vyd = ref.velocity_m_s
    axd, ayd = ref.accel_m_s2
    ex = px - xd
    ey = py - yd
    evx = vx - vxd
    evy = vy - vyd
    V = 0.5 * m * (evx * evx + evy * evy) + 0.5 * k1 * (ex * ex + ey * ey) + e1 * (ex * evx + ey * evy)
    a_x = evx + (e1 / m) * ex
    a_y = evy + (e1 / m) * ey
    c0 = (
        (m * evx + e1 * ex) * axd + (m * evy + e1 * ey) * ayd
        - k1 * (ex * evx + ey * evy)
        - e1 * (evx * evx + evy * evy)
        - gains.eta1 * V
    )
    if gains.objective == "feedforward":
        f0x = m * axd
        f0y = m * ayd
    else:
        f0x = 0.0
        f0y = 0.0
    c_eff = c0 - (a_x * f0x + a_y * f0y)
    fx, fy = f0x, f0y
    active = False
    qx, qy = gains.q_diag
    wx = a_x / qx
    wy = a_y / qy
    den = a_x * wx + a_y * wy
    lam = 0.0
    if c_eff < 0.0 and den > 1e-300:
        lam = c_eff / den
        fx += lam * wx
        fy += lam * wy
        active = True
    tx = fx
    ty = fy + m * model.gravity_m_s2
    theta_c = math.atan2(tx, ty)
    theta_c_rate = math.nan
    if accel_m_s2 is not None:
        # time derivatives along the actual motion
        dvx = accel_m_s2[0] - axd  # ė_v
        dvy = accel_m_s2[1] - ayd
        jxd, jyd = ref.jerk_m_s3
        if gains.objective == "feedforward":
            df0x, df0y = m * jxd, m * jyd
        else:
            df0x = df0y = 0.0
        dfx, dfy = df0x, df0y
        if active:
            da_x = dvx + (e1 / m) * evx
            da_y = dvy + (e1 / m) * evy
            dV = m * (evx * dvx + evy * dvy) + k1 * (ex * evx + ey * evy) + e1 * (evx * evx + evy * evy + ex * dvx + ey * dvy)
            dc0 = (
                (m * dvx + e1 * evx) * axd + (m * dvy + e1 * evy) * ayd
                + (m * evx + e1 * ex) * jxd + (m * evy + e1 * ey) * jyd
                - k1 * (evx * evx + evy * evy + ex * dvx + ey * dvy)
                - 2.0 * e1 * (evx * dvx + evy * dvy)
                - gains.eta1 * dV
            )
            dc_eff = dc0 - (da_x * f0x + da_y * f0y) - (a_x * df0x + a_y * df0y)
            dwx = da_x / qx
            dwy = da_y / qy
            dden = 2.0 * (da_x * wx + da_y * wy)
            dlam = (dc_eff - lam * dden) / den
            dfx += dlam * wx + lam * dwx
            dfy += dlam * wy + lam * dwy
        t2 = tx * tx + ty * ty
        theta_c_rate = (ty * dfx - tx * dfy) / t2 if t2 > 0.0 else 0.0  # T = 0 only with T_y ≤ 0: clipped below
    # _tilt_guard and _thrust_along_axis, inline (two calls and a tuple fewer on the hot path; the same operations)
    lim = gains.max_tilt_rad
    if theta_c > lim or theta_c < -lim or ty <= 0.0:
        mag = math.hypot(tx, ty)
        theta_c = math.copysign(lim, tx if tx != 0.0 else 1.0)
        tx, ty = mag * math.sin(theta_c), mag * math.cos(theta_c)
        clipped = True
        if accel_m_s2 is not None:
            theta_c_rate = 0.0  # held at the limit
    else:
        clipped = False
    f_c = tx * sin_th + ty * cos_th
    share = gains.min_thrust_share
    if share > 0.0:
        floor = share * math.hypot(tx, ty)
        if f_c < floor:
            f_c = floor
    if f_c < 0.0:
        f_c = 0.0
    return PositionResult((fx, fy), (tx, ty), f_c, theta_c, clipped, V, active, (ex, ey), theta_c_rate)


def position_clf(x: Sequence[float], ref: RefSample, gains: PositionGains, model: ModelParams) -> float:
    """V̂ at state x (for tests and logs)."""
    m = model.mass_kg
    ex = x[0] - ref.position_m[0]
    ey = x[1] - ref.position_m[1]
    evx = x[3] - ref.velocity_m_s[0]
    evy = x[4] - ref.velocity_m_s[1]
    return 0.5 * m * (evx * evx + evy * evy) + 0.5 * gains.k1 * (ex * ex + ey * ey) + gains.eps1 * (ex * evx + ey * evy)


# --- the position level's barrier filter (math.md, "The position level's barrier") ---------------------

def project_onto_rows(
    f0: tuple[float, float], rows: Sequence[tuple[float, float, float]], q_diag: tuple[float, float],
    tol: float = 1e-9,
) -> tuple[float, float] | None:
    """The exact solution of ``min ½ (f − f0)ᵀ Q (f − f0)  s.t.  n_j·f ≥ b_j`` for rows (n_x, n_y, b), Q = diag(q_diag),
    or None if no f meets every row (to ``tol`` relative to 1 + |b_j| + |n_j|·|f|).

    In the plane an optimum has at most two active rows with independent normals, so it is one of: f0 itself,
    the Q-projection of f0 onto one row's line, or the crossing of two rows' lines; the feasible candidate of
    least cost is the optimum (the problem is strictly convex: it is unique).
    """
    qx, qy = q_diag
    fx0, fy0 = f0

    def feasible(fx: float, fy: float) -> bool:
        for nx, ny, b in rows:
            if nx * fx + ny * fy - b < -tol * (1.0 + abs(b) + math.hypot(nx, ny) * math.hypot(fx, fy)):
                return False
        return True

    if feasible(fx0, fy0):
        return f0
    best: tuple[float, float, float] | None = None

    def consider(fx: float, fy: float) -> None:
        nonlocal best
        if not (math.isfinite(fx) and math.isfinite(fy)) or not feasible(fx, fy):
            return
        dx = fx - fx0
        dy = fy - fy0
        cost = qx * dx * dx + qy * dy * dy
        if best is None or cost < best[0]:
            best = (cost, fx, fy)

    for nx, ny, b in rows:
        wx = nx / qx
        wy = ny / qy
        den = nx * wx + ny * wy
        if den > 1e-300:
            lam = (b - (nx * fx0 + ny * fy0)) / den
            consider(fx0 + lam * wx, fy0 + lam * wy)
    k = len(rows)
    for i in range(k):
        n1x, n1y, b1 = rows[i]
        for j in range(i + 1, k):
            n2x, n2y, b2 = rows[j]
            det = n1x * n2y - n2x * n1y
            if abs(det) <= 1e-12 * math.hypot(n1x, n1y) * math.hypot(n2x, n2y):
                continue
            consider((b1 * n2y - b2 * n1y) / det, (n1x * b2 - n2x * b1) / det)
    return None if best is None else (best[1], best[2])


def thrust_command(
    fx: float, fy: float, sin_th: float, cos_th: float, gains: PositionGains, model: ModelParams,
) -> tuple[tuple[float, float], float, float, bool]:
    """(T after the tilt guard, F_c, θ_c, clipped) for the net force f: as :func:`solve_position_qp` does."""
    tx = fx
    ty = fy + model.mass_kg * model.gravity_m_s2
    tx, ty, theta_c, clipped = _tilt_guard(tx, ty, math.atan2(tx, ty), gains.max_tilt_rad)
    return (tx, ty), _thrust_along_axis(tx, ty, sin_th, cos_th, gains.min_thrust_share), theta_c, clipped


def filter_position_force(
    pos: PositionResult, rows: Sequence[tuple[float, float, float]], sin_th: float, cos_th: float,
    gains: PositionGains, model: ModelParams,
) -> PositionResult:
    """``pos`` with its net force f* replaced by the nearest f (in the Q metric of the position QP) that meets
    every row n_j·f ≥ b_j, and θ_c, F_c, the tilt guard recomputed from it. Unchanged (the same object) when f*
    meets every row, when there are no rows, or when no f meets them all (the orientation level's own rows
    still hold the barrier then). θ̇_c (analytic source) is taken as 0 on a filtered step."""
    if not rows:
        return pos
    f = project_onto_rows(pos.force_n, rows, gains.q_diag)
    if f is None or f == pos.force_n:
        return pos
    t_vec, f_c, theta_c, clipped = thrust_command(f[0], f[1], sin_th, cos_th, gains, model)
    return pos._replace(force_n=f, thrust_vec_n=t_vec, thrust_cmd_n=f_c, theta_c_rad=theta_c, tilt_clipped=clipped,
                        theta_c_rate_rad_s=0.0 if not math.isnan(pos.theta_c_rate_rad_s) else math.nan,
                        barrier_filtered=True)
