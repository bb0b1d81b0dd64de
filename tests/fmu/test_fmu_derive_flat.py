"""Flatness from the project's own Lagrangian: the rod's force lies along the rod."""

from __future__ import annotations

import pytest

pytest.importorskip("sympy")

from flypend.fmu import derive_flat  # noqa: E402


def test_lagrange_equations_are_the_rod_direction_condition():
    assert derive_flat.lagrange_as_cross_product() == (0, 0)


def test_derived_equations_of_motion_keep_the_force_along_the_rod():
    assert derive_flat.flat_residual() == (0, 0, 0)


def test_check_exits_zero():
    assert derive_flat.main(["--check"]) == 0
