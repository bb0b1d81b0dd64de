"""Linear models about the nominal trajectories, paper Section IV, written out analytically.

Hover (34)-(40) splits into the x-r and y-s systems (5 states, one body-rate input each)
and the vertical double integrator. The circle model (41)-(45) (with the full (41) of
the errata) couples 12 states in C/W with inputs (mu', nu', a). Tests check each matrix
against central finite differences of :mod:`flypend.controllers.dynamics`.

Every model is a :class:`LinearModel`: ``A``, ``B`` and the ``states`` and ``inputs``
name tuples that give their order (from :mod:`flypend.controllers.layout`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import layout
from .nominal import CircleNominal
from .params import PlantModel

__all__ = [
    "LinearModel",
    "hover_lateral_x",
    "hover_lateral_y",
    "hover_vertical",
    "hold_lateral_x",
    "hold_lateral_y",
    "hover_full",
    "circle_model",
    "circle_matrices",
]


@dataclass(frozen=True, slots=True)
class LinearModel:
    """A continuous-time linear model ``x' = A x + B u`` with named signals.

    Attributes
    ----------
    A : ndarray, shape (n, n)
        Made read-only on construction (models are shared by cached designs).
    B : ndarray, shape (n, m)
    states : tuple of str
        Names of the n states, in order.
    inputs : tuple of str
        Names of the m inputs, in order.
    """

    A: np.ndarray
    B: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]

    def __post_init__(self) -> None:
        self.A.setflags(write=False)
        self.B.setflags(write=False)
        n, m = len(self.states), len(self.inputs)
        if self.A.shape != (n, n) or self.B.shape != (n, m):
            raise ValueError(
                f"A {self.A.shape} and B {self.B.shape} do not match {n} states, {m} inputs"
            )

    def to_statespace(self):
        """Return a python-control ``StateSpace`` with named states and inputs (outputs
        are the full state)."""
        import control

        n = len(self.states)
        return control.ss(
            self.A,
            self.B,
            np.eye(n),
            np.zeros((n, len(self.inputs))),
            states=list(self.states),
            inputs=list(self.inputs),
            outputs=list(self.states),
        )


def _lateral(g: float, L: float, sign: float, states, inputs) -> LinearModel:
    # states (pos, vel, pend, pend_dot, angle):
    # pos'' = sign g angle, pend'' = g/L pend - sign g angle
    A = np.zeros((5, 5))
    A[0, 1] = 1.0
    A[1, 4] = sign * g
    A[2, 3] = 1.0
    A[3, 2] = g / L
    A[3, 4] = -sign * g
    B = np.zeros((5, 1))
    B[4, 0] = 1.0
    return LinearModel(A, B, states, inputs)


def hover_lateral_x(plant: PlantModel | None = None) -> LinearModel:
    """The x-r system (34), (36), (38): states (x, vx, r, r_dot, beta), input omega_y."""
    plant = plant or PlantModel()
    return _lateral(plant.g, plant.L, 1.0, layout.HOVER_X_STATES, layout.HOVER_X_INPUTS)


def hover_lateral_y(plant: PlantModel | None = None) -> LinearModel:
    """The y-s system (35), (37), (39): states (y, vy, s, s_dot, gamma), input omega_x.

    It mirrors the x-r system with the sign of g on the angle flipped.
    """
    plant = plant or PlantModel()
    return _lateral(plant.g, plant.L, -1.0, layout.HOVER_Y_STATES, layout.HOVER_Y_INPUTS)


def hover_vertical(plant: PlantModel | None = None) -> LinearModel:
    """The vertical double integrator (40): states (z, vz), input a~."""
    del plant  # independent of the plant numbers
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    return LinearModel(A, B, layout.HOVER_Z_STATES, layout.HOVER_Z_INPUTS)


def _hold(g: float, sign: float, states, inputs) -> LinearModel:
    A = np.zeros((3, 3))
    A[0, 1] = 1.0
    A[1, 2] = sign * g
    B = np.array([[0.0], [0.0], [1.0]])
    return LinearModel(A, B, states, inputs)


def hold_lateral_x(plant: PlantModel | None = None) -> LinearModel:
    """Vehicle alone (36), (38): states (x, vx, beta), input omega_y (position hold)."""
    plant = plant or PlantModel()
    return _hold(plant.g, 1.0, layout.HOLD_X_STATES, layout.HOVER_X_INPUTS)


def hold_lateral_y(plant: PlantModel | None = None) -> LinearModel:
    """Vehicle alone (37), (39): states (y, vy, gamma), input omega_x (position hold)."""
    plant = plant or PlantModel()
    return _hold(plant.g, -1.0, layout.HOLD_Y_STATES, layout.HOVER_Y_INPUTS)


def hover_full(plant: PlantModel | None = None) -> LinearModel:
    """The whole 13-state model linearised at hover, (34)-(40) plus alpha' = omega_z.

    States :data:`~flypend.controllers.layout.STATE_NAMES`, inputs
    :data:`~flypend.controllers.layout.INPUT_NAMES`.
    """
    plant = plant or PlantModel()
    n, m = layout.N_STATES, layout.N_INPUTS
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    for model, inp in (
        (hover_lateral_x(plant), layout.U_WY),
        (hover_lateral_y(plant), layout.U_WX),
        (hover_vertical(plant), layout.U_A),
    ):
        idx = layout.index(model.states)
        A[np.ix_(idx, idx)] = model.A
        B[list(idx), inp] = model.B[:, 0]
    B[layout.I_ALPHA, layout.U_WZ] = 1.0
    return LinearModel(A, B, layout.STATE_NAMES, layout.INPUT_NAMES)


def circle_matrices(
    omega: float, radius: float, p0: float, g: float, L: float
) -> tuple[np.ndarray, np.ndarray]:
    """A and B of (41)-(45) for raw numbers (any R >= 0, including R = 0 with free Omega).

    The caller is responsible for (omega, radius, p0) being an equilibrium (33).
    """
    zeta0 = math.sqrt(L * L - p0 * p0)
    w2g = omega * omega * radius
    mu0 = math.atan(-w2g / g)
    a0 = math.sqrt(g * g + w2g * w2g)
    sm, cm = math.sin(mu0), math.cos(mu0)
    i = {n: k for k, n in enumerate(layout.CIRCLE_STATES)}
    j = {n: k for k, n in enumerate(layout.CIRCLE_INPUTS)}
    A = np.zeros((12, 12))
    B = np.zeros((12, 3))
    for pos in ("u", "v", "w", "p", "q"):
        A[i[pos], i[pos + "_dot"]] = 1.0
    k = zeta0 * zeta0 / (L * L)
    # (41), full form from the errata
    A[i["p_dot"], i["p"]] = k * (omega * omega + g * L * L / zeta0**3)
    A[i["p_dot"], i["q_dot"]] = k * 2.0 * omega
    A[i["p_dot"], i["mu"]] = k * (-(p0 / zeta0) * a0 * sm - a0 * cm)
    B[i["p_dot"], j["a"]] = k * ((p0 / zeta0) * cm - sm)
    # (42)
    A[i["q_dot"], i["q"]] = omega * omega + g / zeta0
    A[i["q_dot"], i["p_dot"]] = -2.0 * omega
    A[i["q_dot"], i["nu"]] = a0
    # (43)
    A[i["u_dot"], i["u"]] = omega * omega
    A[i["u_dot"], i["v_dot"]] = 2.0 * omega
    A[i["u_dot"], i["mu"]] = a0 * cm
    B[i["u_dot"], j["a"]] = sm
    # (44)
    A[i["v_dot"], i["v"]] = omega * omega
    A[i["v_dot"], i["u_dot"]] = -2.0 * omega
    A[i["v_dot"], i["nu"]] = -a0
    # (45)
    A[i["w_dot"], i["mu"]] = -a0 * sm
    B[i["w_dot"], j["a"]] = cm
    # the W angles are integrators of the inputs mu', nu'
    B[i["mu"], j["mu_dot"]] = 1.0
    B[i["nu"], j["nu_dot"]] = 1.0
    return A, B


def circle_model(nominal: CircleNominal) -> LinearModel:
    """The circle model (41)-(45) about ``nominal``: states ``CIRCLE_STATES`` (u, v, w,
    p, q, their rates, mu, nu), inputs ``CIRCLE_INPUTS`` (mu', nu', a~)."""
    A, B = circle_matrices(nominal.omega, nominal.radius, nominal.p0, nominal.g, nominal.L)
    return LinearModel(A, B, layout.CIRCLE_STATES, layout.CIRCLE_INPUTS)
