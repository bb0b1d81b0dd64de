"""LQR designs, paper Section V, computed with python-control's ``control.lqr``.

Only the vehicle position and the control effort are penalised; the pendulum states
carry no weight (V-A). The unpenalised pendulum mode +sqrt(g/L) is unobservable from the
cost, so the Riccati solution mirrors it to -sqrt(g/L) (the least-effort stabilisation).

The control law of every design is ``u~ = -K x~``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .linear import (
    LinearModel,
    circle_model,
    hold_lateral_x,
    hold_lateral_y,
    hover_lateral_x,
    hover_lateral_y,
    hover_vertical,
)
from .nominal import CircleNominal
from .params import CircleTuning, HoverTuning, PlantModel

__all__ = ["LqrDesign", "HoverDesign", "lqr_design", "hover_design", "circle_design"]


@dataclass(frozen=True, slots=True)
class LqrDesign:
    """One LQR design.

    Attributes
    ----------
    model : LinearModel
        The plant it was designed for.
    Q, R : ndarray
        State and input weights.
    K : ndarray, shape (m, n)
        Gain, ``u~ = -K x~``, columns in ``model.states`` order.
    S : ndarray, shape (n, n)
        Riccati solution.
    poles : ndarray, shape (n,)
        Closed-loop poles, eigenvalues of ``A - B K`` [1/s].
    """

    model: LinearModel
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray

    @property
    def stable(self) -> bool:
        """True if every closed-loop pole has a strictly negative real part."""
        return bool(np.all(self.poles.real < 0.0))


def lqr_design(model: LinearModel, Q: np.ndarray, R: np.ndarray) -> LqrDesign:
    """Infinite-horizon continuous LQR for ``model`` with weights ``Q`` and ``R``.

    Raises
    ------
    ValueError
        If the weights have the wrong shape, are not symmetric, Q is not positive
        semidefinite, R is not positive definite, the problem has no stabilising solution
        (e.g. an uncontrollable unstable mode or an unobservable mode on the imaginary
        axis), or the result is not strictly stable.
    """
    import control

    n, m = len(model.states), len(model.inputs)
    Q = np.atleast_2d(np.array(Q, dtype=float))  # copies: made read-only below
    R = np.atleast_2d(np.array(R, dtype=float))
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"weights must be Q {(n, n)} and R {(m, m)}, got {Q.shape}, {R.shape}")
    if not (np.all(np.isfinite(Q)) and np.all(np.isfinite(R))):
        raise ValueError("LQR weights must be finite")
    if not (np.allclose(Q, Q.T) and np.allclose(R, R.T)):
        raise ValueError("LQR weights Q and R must be symmetric")
    if np.min(np.linalg.eigvalsh(Q)) < -1e-12 * max(1.0, np.abs(Q).max()):
        raise ValueError("LQR weight Q must be positive semidefinite")
    if np.min(np.linalg.eigvalsh(R)) <= 0.0:
        raise ValueError("LQR weight R must be positive definite (singular effort penalty)")
    try:
        K, S, _ = control.lqr(model.A, model.B, Q, R)
    except Exception as exc:  # python-control/slycot raise several types
        raise ValueError(
            f"LQR for states {model.states} has no stabilising solution: {exc}"
        ) from None
    K = np.asarray(K, dtype=float)
    S = np.asarray(S, dtype=float)
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(S))):
        raise ValueError(f"LQR for states {model.states} gave a non-finite gain")
    poles = np.linalg.eigvals(model.A - model.B @ K)
    for arr in (Q, R, K, S, poles):
        arr.setflags(write=False)
    design = LqrDesign(model=model, Q=Q, R=R, K=K, S=S, poles=poles)
    if not design.stable:
        raise ValueError(
            f"LQR for states {model.states} is not strictly stable: poles {poles}; "
            "the tuning leaves a marginal mode"
        )
    return design


def _position_weight(model: LinearModel, weights: dict[str, float]) -> np.ndarray:
    Q = np.zeros((len(model.states),) * 2)
    for name, w in weights.items():
        k = model.states.index(name)
        Q[k, k] = w
    return Q


@dataclass(frozen=True, slots=True)
class HoverDesign:
    """The standstill designs (V-A) and the vehicle-only position hold.

    Attributes
    ----------
    x, y : LqrDesign
        The lateral x-r and y-s designs, states ``HOVER_X_STATES`` / ``HOVER_Y_STATES``.
    z : LqrDesign
        The vertical design, states (z, vz), input a~.
    hold_x, hold_y : LqrDesign
        Position hold without a pendulum, states (x, vx, beta) / (y, vy, gamma).
    """

    x: LqrDesign
    y: LqrDesign
    z: LqrDesign
    hold_x: LqrDesign
    hold_y: LqrDesign


def hover_design(plant: PlantModel | None = None, tuning: HoverTuning | None = None) -> HoverDesign:
    """Return the hover designs for ``plant`` with the ratios in ``tuning``.

    Designs are cached per (plant, tuning), both frozen; their arrays are read-only.
    """
    return _hover_design(plant or PlantModel(), tuning or HoverTuning())


@functools.lru_cache(maxsize=64)
def _hover_design(plant: PlantModel, tuning: HoverTuning) -> HoverDesign:
    one = np.eye(1)
    mx, my = hover_lateral_x(plant), hover_lateral_y(plant)
    mz = hover_vertical(plant)
    hx, hy = hold_lateral_x(plant), hold_lateral_y(plant)
    return HoverDesign(
        x=lqr_design(mx, _position_weight(mx, {"x": tuning.lateral_ratio}), one),
        y=lqr_design(my, _position_weight(my, {"y": tuning.lateral_ratio}), one),
        z=lqr_design(mz, _position_weight(mz, {"z": tuning.vertical_ratio}), one),
        hold_x=lqr_design(hx, _position_weight(hx, {"x": tuning.hold_ratio}), one),
        hold_y=lqr_design(hy, _position_weight(hy, {"y": tuning.hold_ratio}), one),
    )


def circle_design(nominal: CircleNominal, tuning: CircleTuning | None = None) -> LqrDesign:
    """Return the coupled circle design (V-B) about ``nominal``.

    ``Q`` weights u~ and v~ with ``horizontal_ratio`` and w~ with ``vertical_ratio``;
    ``R = diag(1, 1, thrust_weight)`` on (mu', nu', a~). Cached per (nominal, tuning);
    the arrays are read-only.
    """
    return _circle_design(nominal, tuning or CircleTuning())


@functools.lru_cache(maxsize=64)
def _circle_design(nominal: CircleNominal, tuning: CircleTuning) -> LqrDesign:
    model = circle_model(nominal)
    Q = _position_weight(
        model,
        {"u": tuning.horizontal_ratio, "v": tuning.horizontal_ratio, "w": tuning.vertical_ratio},
    )
    R = np.diag([1.0, 1.0, tuning.thrust_weight])
    return lqr_design(model, Q, R)
