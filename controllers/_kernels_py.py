"""The pure-Python twin of ``flypend.controllers._kernels`` (``_kernels.c``).

The same functions with the same signatures and the same floats, written over the one
definition of the model in :mod:`~flypend.controllers.dynamics`
(:func:`~flypend.controllers.dynamics.vehicle_dynamics`,
:func:`~flypend.controllers.dynamics.mount_accel`,
:func:`~flypend.controllers.dynamics.pendulum_accel`,
:func:`~flypend.controllers.dynamics.quat_to_euler`,
:func:`~flypend.controllers.dynamics.mount_point`). ``_kernels.c`` spells those out
statement for statement in C; tests/controllers/test_controllers_fastpath.py checks both bit for
bit on random input. The observer runs these where the C is not built, with
``Observer(..., compiled=False)`` or with ``FLYPEND_NO_C_KERNELS=1``.

Units and frames as in :mod:`~flypend.controllers.dynamics`: frame O z up, states in
``STATE_NAMES`` order (x y z vx vy vz alpha beta gamma r s r_dot s_dot) [m, m/s, rad],
inputs (omega_x, omega_y, omega_z [rad/s], a [m/s^2]), times [s].
"""

from __future__ import annotations

import math
import struct
from bisect import bisect_right

from .conversion import body_rates_from_w_rates, to_rotating, yaw_rate_hold
from .dynamics import mount_accel, mount_point, pendulum_accel, quat_to_euler, vehicle_dynamics

__all__ = [
    "propagate",
    "correct",
    "update",
    "measure",
    "wrap_angle",
    "circle_law",
    "circle_step",
    "track_row",
]

_NX, _NU = 13, 4
_TWO_PI = 2.0 * math.pi


def _floats(seq, n: int, what: str) -> list[float]:  # noqa: ANN001
    """``n`` floats of a sequence, as the C's ``read_floats`` (numbers only: ``* 1.0``
    refuses a string with TypeError and keeps the sign of a zero)."""
    out = [float(v * 1.0) for v in seq]
    if len(out) != n:
        raise ValueError(f"{what}: expected {n} values, got {len(out)}")
    return out


def _rk2(
    x: list[float],
    u: list[float],
    c: list[float],
    h: float,
    nsub: int,
    er: float,
    et: float,
    lr: float,
    lt: float,
    g: float,
    L: float,
    pend: bool,
    mount: tuple[float, float] | None,
) -> None:
    """``nsub`` midpoint RK2 substeps of length ``h`` [s]; ``x`` and ``u`` in place.

    ``u`` (the input acting) relaxes towards the command ``c`` as ``c + (u - c) e`` with
    ``e = exp(-t / tau)``: ``er``, ``et`` over a substep, ``lr``, ``lt`` (their square
    roots) over half of one, exact for the first-order lags. ``pend`` False: the
    pendulum is not evaluated and its states end at zero. ``mount = (d, itau)``: the
    pendulum is driven by the acceleration of its base ``d`` [m] along body +z
    (:func:`~flypend.controllers.dynamics.mount_accel`, omega' = (c - u) itau).
    """
    hh = 0.5 * h
    c0, c1, c2, c3 = c
    for _ in range(nsub):
        um = (c0 + (u[0] - c0) * lr, c1 + (u[1] - c1) * lr, c2 + (u[2] - c2) * lr,
              c3 + (u[3] - c3) * lt)  # fmt: skip
        ax, ay, az, ad, bd, gd = vehicle_dynamics(x[6], x[7], x[8], u[0], u[1], u[2], u[3], g)
        if pend:
            pa = (ax, ay, az)
            if mount is not None:
                d, itau = mount
                pa = mount_accel(ax, ay, az, x[6], x[7], x[8], u[0], u[1], u[2],
                                 (c0 - u[0]) * itau, (c1 - u[1]) * itau, d)  # fmt: skip
            rdd, sdd = pendulum_accel(x[9], x[10], x[11], x[12], *pa, g, L)
        vm = (x[3] + hh * ax, x[4] + hh * ay, x[5] + hh * az)
        em = (x[6] + hh * ad, x[7] + hh * bd, x[8] + hh * gd)
        if pend:
            pm = (x[9] + hh * x[11], x[10] + hh * x[12], x[11] + hh * rdd, x[12] + hh * sdd)
        ax, ay, az, ad, bd, gd = vehicle_dynamics(*em, *um, g)
        x[0:9] = (
            x[0] + h * vm[0], x[1] + h * vm[1], x[2] + h * vm[2],
            x[3] + h * ax, x[4] + h * ay, x[5] + h * az,
            x[6] + h * ad, x[7] + h * bd, x[8] + h * gd,
        )  # fmt: skip
        if pend:
            pa = (ax, ay, az)
            if mount is not None:
                pa = mount_accel(ax, ay, az, *em, *um[:3],
                                 (c0 - um[0]) * itau, (c1 - um[1]) * itau, d)  # fmt: skip
            rdd, sdd = pendulum_accel(*pm, *pa, g, L)
            x[9:13] = (x[9] + h * pm[2], x[10] + h * pm[3], x[11] + h * rdd, x[12] + h * sdd)
        u[:] = (c0 + (u[0] - c0) * er, c1 + (u[1] - c1) * er, c2 + (u[2] - c2) * er,
                c3 + (u[3] - c3) * et)  # fmt: skip
    if not pend:
        x[9:13] = (0.0, 0.0, 0.0, 0.0)


def propagate(
    xs,  # noqa: ANN001
    ua,  # noqa: ANN001
    t0: float,
    t1: float,
    hist_t: list[float],
    hist_u: list,
    hover,  # noqa: ANN001
    pend: bool,
    max_substep: float,
    g: float,
    L: float,
    tau_rate: float,
    tau_thrust: float,
    mount_d: float,
    mount_itau: float,
    based: bool,
) -> tuple[list[float], list[float]]:
    """Integrate the estimate ``xs`` (13 floats) from ``t0`` to ``t1`` [s]; ``ua`` is the
    input actually acting at ``t0`` (it follows the commands through the first-order lags
    ``tau_rate``, ``tau_thrust`` [s]; 0: none).

    The commands ``hist_u[i]`` act from ``hist_t[i]`` (sorted lists of one length;
    ``hover`` before the first). The span is integrated piecewise between command times
    with midpoint RK2 substeps of at most ``max_substep`` [s]; ``pend`` False holds the
    pendulum states at zero; ``based`` (with ``pend``) puts its base ``mount_d`` [m]
    along body +z, with ``mount_itau = 1 / tau_rate`` [1/s] (0: no omega' term).

    Returns new lists ``(xs, ua)`` at ``t1``. Raises ValueError where a square root of a
    negative number or the cosine of an infinite angle comes up, ZeroDivisionError at
    the horizontal, OverflowError for more than 1e15 substeps (as the C).
    """
    x = _floats(xs, _NX, "xs")
    u = _floats(ua, _NU, "ua")
    hover = _floats(hover, _NU, "hover")
    if not (isinstance(hist_t, list) and isinstance(hist_u, list)) or len(hist_t) != len(hist_u):
        raise TypeError("hist_t and hist_u must be lists of one length")
    t0, t1, max_sub = float(t0), float(t1), float(max_substep)
    tr, tt = float(tau_rate), float(tau_thrust)
    pend = bool(pend)
    mount = (float(mount_d), float(mount_itau)) if based and pend else None
    n = len(hist_t)
    i = bisect_right(hist_t, t0)
    c = _floats(hist_u[i - 1], _NU, "hist_u") if i else hover
    a = t0
    while a < t1:
        hi = hist_t[i] if i < n else 0.0
        b = hi if i < n and hi < t1 else t1
        span = b - a
        if span <= 0.0:  # a command acting at the same instant as the previous one
            c = _floats(hist_u[i], _NU, "hist_u")
            i += 1
            continue
        ratio = span / max_sub - 1e-9 if max_sub != 0.0 else math.inf
        if math.isnan(ratio):
            raise ValueError("cannot convert float NaN to integer")
        if not ratio <= 1e15:  # as the C: the Python would run for ever
            raise OverflowError("too many substeps")
        nsub = max(1, math.ceil(ratio))
        h = span / nsub
        er = math.exp(-h / tr) if tr > 0.0 else 0.0
        et = math.exp(-h / tt) if tt > 0.0 else 0.0
        _rk2(x, u, c, h, nsub, er, et, math.sqrt(er), math.sqrt(et), g, L, pend, mount)
        if b < t1 or (i < n and hi == t1):
            c = _floats(hist_u[i], _NU, "hist_u")
            i += 1
        a = b
    return x, u


def correct(xs, innov, gain) -> list[float]:  # noqa: ANN001
    """``xs[i] + sum_j gain[i][j] innov[j]`` for the rows of ``gain`` (a 2-D array or
    sequence of rows), the other entries of ``xs`` (13 floats) copied; each sum left to
    right from 0.0 (numpy's dot may sum in another order, so it would not give the same
    floats)."""
    out = _floats(xs, _NX, "xs")
    rows = gain.tolist() if hasattr(gain, "tolist") else gain
    e = [float(v * 1.0) for v in innov]
    for i, row in enumerate(rows):
        acc = 0.0
        for gij, ej in zip(row, e, strict=True):
            acc += gij * ej
        out[i] = out[i] + acc
    return out


def wrap_angle(a: float) -> float:
    """``a`` [rad] wrapped to [-pi, pi] (``round`` halves to even, as C's nearbyint)."""
    if a > math.pi or a < -math.pi:
        return a - _TWO_PI * round(a / _TWO_PI)
    return a


def update(
    xs, ua, t0, t1, hist_t, hist_u, hover, pend, max_substep, g, L, tau_rate, tau_thrust,
    mount_d, mount_itau, based, meas, seen, gain, gain_vehicle, limits, hold,
) -> tuple[int, list[float] | None, list[float] | None, bool, float]:  # fmt: skip  # noqa: ANN001
    """The observer's prediction to ``t1`` [s] and correction with one sample.

    The first 16 arguments are :func:`propagate`'s, from the estimate ``xs`` at ``t0``;
    if the pendulum falls over on the way (r^2 + s^2 reaching L^2: ValueError or
    ZeroDivisionError) the vehicle alone is propagated. ``meas`` (8 floats,
    ``MEASURED_NAMES``: x y z [m, O], alpha beta gamma [rad], r s [m]) and ``seen``
    (the marker is valid) are the sample; the innovation (alpha wrapped to [-pi, pi])
    is refused beyond ``limits = (position [m], angle [rad])`` (None: no limit). The
    correction uses ``gain`` (13 x 8) with the pendulum seen and propagated, else
    ``gain_vehicle`` (9 x 6), restarting the pendulum from the marker where it is seen
    and zeroing it where it is neither seen nor propagated. ``hold`` (on the ground):
    the translation is pinned to ``xs`` while predicting and to ``meas`` after.

    Returns
    -------
    (code, xs, ua, pendulum_valid, dvz)
        ``code`` 0 (corrected): the estimate (alpha wrapped) and acting input at
        ``t1``, whether the pendulum estimate is valid, and the correction of vz
        [m/s]. 1 (position) or 2 (attitude): refused, ``(code, None, None, False,
        0.0)``.
    """
    x0 = _floats(xs, _NX, "xs")
    model = (max_substep, g, L, tau_rate, tau_thrust, mount_d, mount_itau, based)
    y = _floats(meas, 8, "meas")
    seen, hold = bool(seen), bool(hold)
    if limits is not None:
        lp, la = _floats(limits, 2, "limits")
    pend = bool(pend)
    try:
        x, u = propagate(x0, ua, t0, t1, hist_t, hist_u, hover, pend, *model)
    except (ValueError, ZeroDivisionError):  # the pendulum fell over on the way
        pend = False
        x, u = propagate(x0, ua, t0, t1, hist_t, hist_u, hover, False, *model)
    if hold:  # on the ground: the vehicle does not move
        x[0], x[1], x[2] = x0[0], x0[1], x0[2]
        x[3] = x[4] = x[5] = 0.0
    ia = wrap_angle(y[3] - x[6])
    innov = [y[0] - x[0], y[1] - x[1], y[2] - x[2], ia, y[4] - x[7], y[5] - x[8]]
    if limits is not None:
        if not (abs(innov[0]) <= lp and abs(innov[1]) <= lp and abs(innov[2]) <= lp):
            return 1, None, None, False, 0.0
        if not (abs(ia) <= la and abs(innov[4]) <= la and abs(innov[5]) <= la):
            return 2, None, None, False, 0.0
    vz_pred = x[5]
    if seen and pend:
        innov += [y[6] - x[9], y[7] - x[10]]
        x = correct(x, innov, gain)
    else:
        x = correct(x, innov, gain_vehicle)
        if seen:  # (re)start the pendulum estimate from the marker
            x[9], x[10], x[11], x[12] = y[6], y[7], 0.0, 0.0
        elif not pend:
            x[9] = x[10] = x[11] = x[12] = 0.0
        # else: marker missed once, keep the propagated pendulum estimate
    dvz = x[5] - vz_pred
    if hold:  # on the ground: translation pinned to the measurement
        x[0], x[1], x[2] = y[0], y[1], y[2]
        x[3] = x[4] = x[5] = 0.0
    x[6] = wrap_angle(x[6])
    return 0, x, u, seen or pend, dvz


def measure(
    position,  # noqa: ANN001
    quaternion,  # noqa: ANN001
    marker,  # noqa: ANN001
    mount_offset: float,
    pendulum_length: float,
    L: float,
    tolerance: float,
) -> tuple[tuple[float, ...], bool]:
    """One motion-capture sample to the measured states ``((x, y, z, alpha, beta, gamma,
    r, s), seen)`` [m, rad]; ``r, s`` NaN unless ``seen``: the marker (3 floats, O [m])
    is finite, above the pendulum's base and within ``tolerance`` (relative) of
    ``pendulum_length`` [m] from it; then ``(r, s)`` is the base-to-marker direction
    scaled to ``L`` [m]. Position [m, O] and quaternion (body to O, scalar first) as
    the motion capture gives them; the base is ``mount_offset`` [m] along body +z.
    (The C takes only tuples of exact floats and returns None for anything else.)"""
    qw, qx, qy, qz = quaternion
    alpha, beta, gamma = quat_to_euler(qw, qx, qy, qz)
    x, y, z = float(position[0]), float(position[1]), float(position[2])
    bx, by, bz = mount_point(x, y, z, quaternion, mount_offset)
    dx, dy, dz = float(marker[0]) - bx, float(marker[1]) - by, float(marker[2]) - bz
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    ell = pendulum_length
    seen = math.isfinite(dist) and dz > 0.0 and abs(dist - ell) <= tolerance * ell
    if seen:
        k = L / dist  # normalise: the tube is rigid
        return (x, y, z, alpha, beta, gamma, k * dx, k * dy), True
    return (x, y, z, alpha, beta, gamma, math.nan, math.nan), False


def circle_law(xs, tau_c, nom, center, xc0, kc, tau_rate, alpha_dot) -> tuple[float, ...]:  # noqa: ANN001
    """The circle law of ``PendulumController`` without integral action or lap learning
    (Hehn & D'Andrea 2011, Sec. V): the projected estimate ``xs`` (13 floats,
    ``STATE_NAMES``) at ``tau_c`` [s] on the circle ``nom`` (a
    :class:`~flypend.controllers.nominal.CircleNominal`) about ``center`` [m, O], in the
    rotating frame C (:func:`~flypend.controllers.conversion.to_rotating`), its error
    from the nominal ``xc0`` (12 floats) fed back with the gain rows ``kc`` (3 rows of 12
    floats: mu', nu', a), the W rates turned into body rates with the yaw rate
    ``alpha_dot`` [rad/s] held, plus ``tau_rate`` [s] times the nominal body rates'
    derivative (0: none).

    Returns 19 floats: the command (omega_x, omega_y, omega_z [rad/s], a [m/s^2]), the
    nominal (x, y, z, r, s) in O [m], the errors of ``xs`` from it (x..s) [m] and the
    first five rotating-frame errors (u, v, w, p, q) [m].
    """
    omega = nom.omega
    theta = omega * tau_c
    xc = to_rotating(xs, theta, omega, center)
    err = [a - b for a, b in zip(xc, xc0, strict=True)]
    k0, k1, k2 = kc
    mu_dot, nu_dot = -_dot(k0, err), -_dot(k1, err)
    a = nom.a0 - _dot(k2, err)
    c, s = math.cos(theta), math.sin(theta)
    lead = nom.body_rate_derivatives(tau_c) if tau_rate > 0.0 else None
    alpha, beta, gamma = xs[6], xs[7], xs[8]
    mu, nu = xc[10], xc[11]
    wx, wy = body_rates_from_w_rates(alpha, beta, gamma, mu, nu, mu_dot, nu_dot, theta, omega)
    wz = yaw_rate_hold(beta, gamma, wy, alpha_dot)
    if tau_rate > 0.0:
        wx += tau_rate * lead[0]
        wy += tau_rate * lead[1]
        wz += tau_rate * lead[2]
    cx, cy, cz = center
    nx, ny, nr, ns = cx + nom.radius * c, cy + nom.radius * s, nom.p0 * c, nom.p0 * s
    e = (xs[0] - nx, xs[1] - ny, xs[2] - cz, xs[9] - nr, xs[10] - ns)
    return (wx, wy, wz, a, nx, ny, cz, nr, ns, *e, *err[:5])


def circle_step(
    xs,  # noqa: ANN001
    ua,  # noqa: ANN001
    t0: float,
    t1: float,
    hist_t: list[float],
    hist_u: list,
    hover,  # noqa: ANN001
    pend: bool,
    max_substep: float,
    g: float,
    L: float,
    tau_rate: float,
    tau_thrust: float,
    mount_d: float,
    mount_itau: float,
    based: bool,
    hold: bool,
    tau_c: float,
    law: tuple,
) -> tuple[float, ...]:
    """The command step on the circle: the estimate projected (:func:`propagate`, the
    same first 16 arguments; once more without the pendulum if it falls on the way, as
    ``Observer.project_with_input``; with ``hold`` the position kept from ``xs`` and the
    velocity zero), then :func:`circle_law` at ``tau_c`` [s] on the circle with
    ``law = (nom, center, xc0, kc, tau_rate, yaw_gain)`` and the yaw rate
    ``-yaw_gain * alpha`` [rad/s] held.

    Returns 32 floats: the command (omega_x, omega_y, omega_z [rad/s], a [m/s^2]), the
    projected estimate (13, ``STATE_NAMES``), the errors (x..s) from the nominal [m], the
    rotating-frame errors (u..q) [m] and the nominal (x, y, z, r, s) in O [m] (the
    diagnostics' order: ``est_*``, ``*_est_err``, ``nom_*``).
    """
    try:
        x, _ = propagate(
            xs, ua, t0, t1, hist_t, hist_u, hover, pend, max_substep, g, L, tau_rate,
            tau_thrust, mount_d, mount_itau, based,
        )  # fmt: skip
    except (ValueError, ZeroDivisionError):  # the pendulum fell on the way
        x, _ = propagate(
            xs, ua, t0, t1, hist_t, hist_u, hover, False, max_substep, g, L, tau_rate,
            tau_thrust, mount_d, mount_itau, based,
        )  # fmt: skip
    if hold:  # on the ground: the vehicle does not move
        x[0], x[1], x[2] = xs[0], xs[1], xs[2]
        x[3] = x[4] = x[5] = 0.0
    nom, center, xc0, kc, law_tau_rate, yaw_gain = law
    r = circle_law(x, tau_c, nom, center, xc0, kc, law_tau_rate, -yaw_gain * x[6])
    return (*r[:4], *x, *r[9:19], *r[4:9])


def track_row(
    dst: memoryview,
    k: int,
    t: float,
    out: memoryview,
    ip: int,
    ir: int,
    L: float,
    nominal: tuple[float, ...],
    dropped: object,
    on_vehicle: object,
    held: object,
    mode: object,
    engaged: object,
    circling: object,
    vmode: object,
    failsafe: object,
    est,  # noqa: ANN001
    cmd,  # noqa: ANN001
    inputs,  # noqa: ANN001
) -> None:
    """One row of tracking errors as doubles into the bytes ``dst`` from byte ``k`` on.

    ``out`` the vehicle's true outputs (float64 items; position x, y, z [m, O] from
    ``ip``, pendulum offset r, s [m, O] from ``ir``), ``nominal`` the nominal
    (x, y, z, r, s [m, O], phase eta [rad]) and ``L`` the pendulum's length [m]. The row:
    ``t`` [s], the outputs, ``dropped``, the pendulum height ``sqrt(max(L^2 - r^2 - s^2,
    0))`` [m], ``on_vehicle``, ``held``, ``mode``, ``engaged``, ``circling``, ``vmode``,
    ``failsafe`` (numbers, as ``float``), eta, the nominal (x..s), the errors truth minus
    nominal (x..s in O; r, s NaN unless ``on_vehicle`` is true), the errors in the frame
    C turned by eta (u, v, w, p, q), then ``est``, ``cmd`` and ``inputs`` (float
    sequences).
    """
    t, L = float(t * 1.0), float(L * 1.0)
    nx, ny, nz, nr, ns, eta = _floats(nominal, 6, "track_row: nominal")
    flags = _floats((dropped, on_vehicle, held, mode, engaged, circling, vmode, failsafe), 8, "")
    if out.format != "d" or not 0 <= ip <= len(out) - 3 or not 0 <= ir <= len(out) - 2:
        raise ValueError(
            "track_row: out must be float64 outputs holding x, y, z at ip and r, s at ir"
        )
    x, y, z, r, s = out[ip], out[ip + 1], out[ip + 2], out[ir], out[ir + 1]
    ex, ey, ez = x - nx, y - ny, z - nz
    er, es = (r - nr, s - ns) if on_vehicle else (math.nan, math.nan)
    ce, se = math.cos(eta), math.sin(eta)
    h2 = L * L - r * r - s * s
    row = [t, *out.tolist(), flags[0], math.sqrt(0.0 if h2 < 0.0 else h2), *flags[1:]]
    row += (
        eta,
        nx, ny, nz, nr, ns,
        ex, ey, ez, er, es,
        ce * ex + se * ey, -se * ex + ce * ey, ez,
        ce * er + se * es, -se * er + ce * es,
    )  # fmt: skip
    for seq, what in ((est, "est"), (cmd, "cmd"), (inputs, "inputs")):
        row += _floats(seq, len(seq), what)
    n = 8 * len(row)
    if k < 0 or k > dst.nbytes - n:
        raise ValueError(f"track_row: a row of {n} bytes at {k} overruns {dst.nbytes}")
    dst[k : k + n] = struct.pack(f"{len(row)}d", *row)


def _dot(k, x) -> float:  # noqa: ANN001
    """``sum(k_i x_i)``, left to right from 0.0 (as ``sum`` of floats)."""
    acc = 0.0
    for a, b in zip(k, x, strict=True):
        acc += a * b
    return acc
