"""The pendulum equations (12): derived from (9), committed as C, reduce to (15)-(16)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

sp = pytest.importorskip("sympy")

from flypend.fmu import derive  # noqa: E402


def test_generated_header_is_up_to_date():
    res = subprocess.run(
        [sys.executable, "-m", "flypend.fmu.derive", "--check"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert derive.HEADER_PATH.read_text() == derive.emit_c()
    assert "DO NOT EDIT" in derive.HEADER_PATH.read_text()


def test_check_fails_on_a_stale_header(tmp_path):
    stale = tmp_path / "pendulum_eom.h"
    stale.write_text(derive.emit_c().replace("*r_dd =", "*r_dd = 1.0 +"))
    assert derive.main(["--check", "--out", str(stale)]) == 1
    assert derive.main(["--out", str(stale)]) == 0
    assert derive.main(["--check", "--out", str(stale)]) == 0


def test_base_at_rest_reduces_exactly_to_paper_15_16():
    assert derive.paper_15_16_residual() == (0, 0)


def test_base_acceleration_enters_as_an_inertial_force():
    """At r = s = 0 the pendulum sees minus the base's horizontal acceleration."""
    rdd, sdd = derive.derive()
    S = {k: sp.Symbol(k, real=True) for k in ("r", "s", "rd", "sd", "xdd", "ydd", "zdd")}
    at0 = {S["r"]: 0, S["s"]: 0, S["rd"]: 0, S["sd"]: 0}
    assert sp.simplify(rdd.subs(at0) + S["xdd"]) == 0
    assert sp.simplify(sdd.subs(at0) + S["ydd"]) == 0


def test_derived_equations_match_newton_with_a_constraint_force():
    """Independent check: unit point mass on a rod, base accelerating, in Cartesian form.

    The mass at base + (r, s, zeta) obeys p_dd = -g e_z + lambda (r, s, zeta) - base_dd
    relative to the base, with lambda fixed by the constraint |(r, s, zeta)| = L.
    """
    rdd_e, sdd_e = derive.derive()
    syms = sorted(rdd_e.free_symbols | sdd_e.free_symbols, key=lambda s: s.name)
    f = sp.lambdify(syms, [rdd_e, sdd_e], "numpy")
    rng = np.random.default_rng(7)
    L, g = 0.565, 9.81
    for _ in range(20):
        r, s = rng.uniform(-0.3, 0.3, 2)
        rd, sd = rng.uniform(-1, 1, 2)
        acc = rng.uniform(-5, 5, 3)
        zeta = np.sqrt(L**2 - r**2 - s**2)
        zd = -(r * rd + s * sd) / zeta
        p = np.array([r, s, zeta])
        v = np.array([rd, sd, zd])
        # tension from d2/dt2 |p|^2 = 0: p . p_dd + |v|^2 = 0
        force = -np.array([0.0, 0.0, g]) - acc
        lam = -(v @ v + p @ force) / (p @ p)
        pdd = force + lam * p
        vals = dict(r=r, s=s, rd=rd, sd=sd, xdd=acc[0], ydd=acc[1], zdd=acc[2], g=g, zeta=zeta)
        got = f(*(vals[s.name] for s in syms))
        np.testing.assert_allclose(got, pdd[:2], rtol=1e-12, atol=1e-12)
