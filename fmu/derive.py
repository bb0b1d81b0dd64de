"""Derive the pendulum's equations of motion (12) from the Lagrangian (9) and emit C.

The pendulum (unit mass, Section II-B of the paper) has generalised coordinates
``r, s``: its centre of mass minus its base, along x and y of the inertial frame O,
with ``zeta = sqrt(L^2 - r^2 - s^2)`` (8). The base moves with a prescribed
acceleration ``(xdd, ydd, zdd)`` in O. Lagrange's equations (10)-(11) are linear in
``(r_dd, s_dd)``; we solve the 2x2 system and write the result as C into
``src/pendulum_eom.h``, which is committed. The paper's printed (13)-(14) are garbled;
this derivation replaces them. With the base at rest the result reduces exactly to
(15)-(16) (see :func:`paper_15_16_residual`).

Forces on the pendulum (the air's drag along the tube, a push) enter as generalised
forces. A force ``f`` at distance ``l`` from the base, at ``base + (l/L) (r, s, zeta)``,
does the virtual work ``f . (l/L) d(r, s, zeta)``: the same as the force ``(l/L) f`` at
the centre of mass. So any forces on the tube act through one vector, their equivalent
force at the centre of mass per unit pendulum mass,
``(fx, fy, fz) = (1 / (m L)) sum_i l_i f_i`` [m/s^2] (an integral for a distributed
load), with ``Q_q = (fx, fy, fz) . dP/dq`` in Lagrange's equations
``d/dt dT/dq' - dT/dq + dV/dq = Q_q`` (:func:`derive_forced`). The accelerations are
linear in it; :func:`forcing` is that part (the tangential projection of the force:
a force along the tube does nothing), emitted as ``pendulum_force_eom``, which the
FMU adds only when a force acts (so without one the floats are those of (12)).

Run ``python -m flypend.fmu.derive`` to regenerate the header, or with ``--check`` to
exit with status 1 if regenerating would change it.

Only this module of ``flypend.fmu`` imports sympy.
"""

from __future__ import annotations

import argparse
import functools
import re
import sys
from pathlib import Path

import sympy as sp
from sympy.core import random as sp_random

__all__ = [
    "HEADER_PATH",
    "SYMBOLS",
    "derive",
    "derive_forced",
    "emit_c",
    "forcing",
    "paper_15_16_residual",
    "main",
]

HEADER_PATH = Path(__file__).resolve().parent / "src" / "pendulum_eom.h"

#: The derivation's sympy symbols by name (shared with :mod:`flypend.fmu.derive_flat`).
SYMBOLS = dict(
    r=sp.Symbol("r", real=True),
    s=sp.Symbol("s", real=True),
    rd=sp.Symbol("rd", real=True),
    sd=sp.Symbol("sd", real=True),
    xdd=sp.Symbol("xdd", real=True),
    ydd=sp.Symbol("ydd", real=True),
    zdd=sp.Symbol("zdd", real=True),
    g=sp.Symbol("g", positive=True),
    L=sp.Symbol("L", positive=True),
    zeta=sp.Symbol("zeta", positive=True),
    fx=sp.Symbol("fx", real=True),
    fy=sp.Symbol("fy", real=True),
    fz=sp.Symbol("fz", real=True),
)


#: The seed of sympy's random numbers before each derivation: ``sp.factor`` picks random
#: evaluation points (Wang's algorithm), and some draws take it many minutes where
#: others take seconds; fixed, every run does the same work (the result is the same).
FACTOR_SEED = 0


@functools.cache
def derive() -> tuple[sp.Expr, sp.Expr]:
    """Return ``(r_dd, s_dd)`` from Lagrange's equations of (9).

    Returns
    -------
    tuple of sympy.Expr
        Accelerations [m/s^2] in the symbols ``r, s, rd, sd, xdd, ydd, zdd, g, zeta``
        (``zeta`` > 0, the pendulum's height above its base [m]); ``L`` enters only
        through ``zeta`` and appears as ``L**2 = r**2 + s**2 + zeta**2``.
    """
    return _lagrange(forced=False)


@functools.cache
def derive_forced() -> tuple[sp.Expr, sp.Expr]:
    """Return ``(r_dd, s_dd)`` of (9) with the generalised forces of a force
    ``(fx, fy, fz)`` [m/s^2, per unit mass, in O] at the centre of mass (module doc)."""
    return _lagrange(forced=True)


@functools.cache
def forcing() -> tuple[sp.Expr, sp.Expr]:
    """Return the part of :func:`derive_forced` that the force adds to :func:`derive`.

    It is linear in ``(fx, fy, fz)`` and depends only on ``r, s, zeta`` (not on the
    rates, the base or gravity); checked here.
    """
    S = SYMBOLS
    f = (S["fx"], S["fy"], S["fz"])
    out = []
    pairs = list(zip(derive_forced(), derive(), strict=True))
    sp_random.seed(FACTOR_SEED)
    for full, free in pairs:
        e = sp.factor(sp.cancel(full - free))
        if sp.simplify(e - sum(e.diff(c) * c for c in f)) != 0:
            raise RuntimeError("the generalised force must enter linearly")
        if e.free_symbols - {S["r"], S["s"], S["zeta"], *f}:
            raise RuntimeError(f"the forced part depends on {e.free_symbols}")
        out.append(e)
    return out[0], out[1]


def _lagrange(forced: bool) -> tuple[sp.Expr, sp.Expr]:
    sp_random.seed(FACTOR_SEED)
    t = sp.Symbol("t", real=True)
    S = SYMBOLS
    r, s = sp.Function("r")(t), sp.Function("s")(t)
    x, y, z = (sp.Function(n)(t) for n in ("x", "y", "z"))
    zeta = sp.sqrt(S["L"] ** 2 - r**2 - s**2)
    # (9): unit mass; d(zeta)/dt = -(r r' + s s')/zeta
    vel = (x.diff(t) + r.diff(t), y.diff(t) + s.diff(t), z.diff(t) + zeta.diff(t))
    lag = sp.Rational(1, 2) * sum(c**2 for c in vel) - S["g"] * (z + zeta)
    eqs = [sp.diff(lag.diff(q.diff(t)), t) - lag.diff(q) for q in (r, s)]  # (10), (11)
    if forced:  # Q_q = f . dP/dq, P = base + (r, s, zeta)
        f = (S["fx"], S["fy"], S["fz"])
        pos = (x + r, y + s, z + zeta)
        eqs = [
            e - sum(fc * pc.diff(q) for fc, pc in zip(f, pos, strict=True))
            for e, q in zip(eqs, (r, s), strict=True)
        ]
    rdd, sdd = sp.symbols("rdd sdd", real=True)
    xd, yd, zd = sp.symbols("xd yd zd", real=True)
    subs = [
        (r.diff(t, 2), rdd),
        (s.diff(t, 2), sdd),
        (x.diff(t, 2), S["xdd"]),
        (y.diff(t, 2), S["ydd"]),
        (z.diff(t, 2), S["zdd"]),
        (x.diff(t), xd),
        (y.diff(t), yd),
        (z.diff(t), zd),
        (r.diff(t), S["rd"]),
        (s.diff(t), S["sd"]),
        (r, S["r"]),
        (s, S["s"]),
    ]
    eqs = [e.subs(subs) for e in eqs]
    if any(e.has(sp.Derivative) for e in eqs):
        raise RuntimeError("unsubstituted derivative left in Lagrange's equations")
    sol = sp.solve(eqs, [rdd, sdd], dict=True)
    if len(sol) != 1:
        raise RuntimeError(f"expected one solution of the 2x2 system, got {len(sol)}")
    lsq = S["r"] ** 2 + S["s"] ** 2 + S["zeta"] ** 2
    out = []
    for k in (rdd, sdd):
        e = sol[0][k].subs(S["L"], sp.sqrt(lsq))
        e = sp.factor(sp.cancel(e))
        if e.free_symbols & {xd, yd, zd}:
            raise RuntimeError("the base velocity must drop out of (12)")
        out.append(e)
    return out[0], out[1]


def paper_15_16_residual() -> tuple[sp.Expr, sp.Expr]:
    """Return (derived - paper) for (15)-(16) with the base at rest, simplified.

    Both entries are exactly zero when the derivation agrees with the paper.
    """
    S = SYMBOLS
    r, s, rd, sd, g, zeta = (S[k] for k in ("r", "s", "rd", "sd", "g", "zeta"))
    lsq = r**2 + s**2 + zeta**2
    common = (g * zeta**3 - lsq * (rd**2 + sd**2) + (s * rd - r * sd) ** 2) / (lsq * zeta**2)
    rdd, sdd = derive()
    rest = {S["xdd"]: 0, S["ydd"]: 0, S["zdd"]: 0}
    return (
        sp.simplify(rdd.subs(rest) - r * common),
        sp.simplify(sdd.subs(rest) - s * common),
    )


def emit_c() -> str:
    """Return the text of ``pendulum_eom.h``."""
    lines = [
        "/* pendulum_eom.h: the pendulum's equations of motion (12) of Hehn & D'Andrea (2011).",
        " *",
        " * Generated by fmu/derive.py (python -m flypend.fmu.derive) from the Lagrangian (9).",
        " * DO NOT EDIT: regenerate instead; a test checks that this file is up to date.",
        " *",
        " * r, s [m]: pendulum centre of mass minus base along x, y of O; rd, sd [m/s] rates;",
        " * zeta = sqrt(L^2 - r^2 - s^2) > 0 [m]; xdd, ydd, zdd [m/s^2]: base acceleration",
        " * in O; g [m/s^2] gravity along -z. Writes r_dd, s_dd [m/s^2].",
        " */",
        "#ifndef FLYPEND_PENDULUM_EOM_H",
        "#define FLYPEND_PENDULUM_EOM_H",
        "",
        "#include <math.h>",
        "",
        "static inline void pendulum_eom(double L, double g, double r, double s, double rd,",
        "                                double sd, double zeta, double xdd, double ydd,",
        "                                double zdd, double *r_dd, double *s_dd)",
        "{",
    ]
    lines += _c_body(derive(), ("L", "g", "r", "s", "rd", "sd", "zeta", "xdd", "ydd", "zdd"))
    lines += [
        "",
        "/* What a force adds to r_dd, s_dd [m/s^2]: (fx, fy, fz) [m/s^2] in O is the forces'",
        " * equivalent at the centre of mass per unit pendulum mass, (1 / (m L)) sum l_i f_i",
        " * for forces f_i at l_i along the tube (generalised forces of the Lagrangian (9)). */",
        "static inline void pendulum_force_eom(double L, double r, double s, double zeta,",
        "                                      double fx, double fy, double fz, double *r_dd,",
        "                                      double *s_dd)",
        "{",
    ]
    lines += _c_body(forcing(), ("L", "r", "s", "zeta", "fx", "fy", "fz"))
    lines += ["", "#endif /* FLYPEND_PENDULUM_EOM_H */", ""]
    return "\n".join(lines)


def _c_body(exprs: tuple[sp.Expr, sp.Expr], args: tuple[str, ...]) -> list[str]:
    """The C statements writing ``*r_dd``, ``*s_dd`` from ``exprs`` (``L^2`` in place of
    ``r^2 + s^2 + zeta^2``), and the closing brace."""
    S = SYMBOLS
    lsq = S["r"] ** 2 + S["s"] ** 2 + S["zeta"] ** 2
    exprs = [e.subs(lsq, S["L"] ** 2) for e in exprs]
    reps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t"))
    # small integer powers of symbols as products: pow() is a libm call at -O2
    small_pow = {
        "Pow": [
            (
                lambda b, e: b.is_Symbol and e.is_Integer and 2 <= e <= 4,
                lambda b, e: "(" + "*".join([b] * int(e)) + ")",
            ),
            (lambda b, e: True, "pow"),
        ]
    }

    def c(e: sp.Expr) -> str:
        text = sp.ccode(e, user_functions=small_pow)
        # and small negative powers as a division (sympy prints them as pow(x, -n))
        return re.sub(
            r"pow\((\w+), -([234])\)",
            lambda mo: "(1.0/(" + "*".join([mo.group(1)] * int(mo.group(2))) + "))",
            text,
        )

    lines = [f"    const double {sym} = {c(e)};" for sym, e in reps]
    lines.append(f"    *r_dd = {c(reduced[0])};")
    lines.append(f"    *s_dd = {c(reduced[1])};")
    used = set().union(*(e.free_symbols for e in exprs))
    for name in args:
        if S[name] not in used:
            lines.append(f"    (void){name};")
    return lines + ["}"]


def main(argv: list[str] | None = None) -> int:
    """Regenerate the header, or with ``--check`` report whether it is stale."""
    p = argparse.ArgumentParser(prog="python -m flypend.fmu.derive", description=__doc__)
    p.add_argument("--check", action="store_true", help="exit 1 if the file would change")
    p.add_argument("--out", type=Path, default=HEADER_PATH, help="header to write or check")
    args = p.parse_args(argv)
    text = emit_c()
    if args.check:
        old = args.out.read_text() if args.out.exists() else ""
        if old != text:
            print(f"{args.out} is stale: run python -m flypend.fmu.derive", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date")
        return 0
    args.out.write_text(text)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
