"""LQR designs, paper Section V, computed with python-control's ``control.lqr``.

Only the vehicle position and the control effort are penalised; the pendulum states
carry no weight (V-A). The unpenalised pendulum mode +sqrt(g/L) is unobservable from the
cost, so the Riccati solution mirrors it to -sqrt(g/L) (the least-effort stabilisation).

The control law of every design is ``u~ = -K x~``.

Beyond the paper (options of :class:`~flypend.controllers.controller.ControllerConfig`):

- ``integral``: each position-penalised model is augmented with the integral of its
  position error (:func:`with_integrals`); on the circle the integrals are of the error
  in O, expressed in C, so they rotate at -Omega there (:func:`circle_integral_model`).
- ``dt``: the same continuous cost minimised over zero-order-hold inputs held for ``dt``
  (the command period): the exact sampled-data LQR (:func:`dlqr_design`, Van Loan's
  discretisation of the cost, then ``control.dlqr``).

python-control and scipy.linalg (together about 0.5 s of start-up) are imported only
when a design is computed. A
:class:`SolutionCache` (the harness passes one on disk) keeps the solutions between
processes, keyed by :func:`solution_key`: every input of the solve and the versions of
the libraries that compute it. An entry is used only if it solves its equation
(:func:`care_defect`, :func:`dare_defect`: shapes, finite values, the Riccati residual,
the gain from the solution, a stable closed loop), with numpy alone; one that does not
is solved again and saved over, and the cache is told why (``SolutionCache.reject``).
This module opens no file itself.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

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
from .params import CircleTuning, HoverTuning, IntegralTuning, PlantModel

__all__ = [
    "NoDesignError",
    "LqrDesign",
    "HoverDesign",
    "SolutionCache",
    "solution_key",
    "cached_solution",
    "care_defect",
    "dare_defect",
    "lqr_design",
    "dlqr_design",
    "discretize",
    "with_integrals",
    "with_input_lag",
    "circle_integral_model",
    "hover_design",
    "circle_design",
]


class NoDesignError(ValueError):
    """No stabilising design exists for this set-up: the Riccati equation has no
    stabilising solution, or its result is not finite or not strictly stable. Bad
    weights or arguments raise a plain ValueError instead."""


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
        Closed-loop poles: eigenvalues of ``A - B K`` [1/s] (continuous), or of
        ``Phi - Gamma K`` (discrete, dimensionless).
    dt : float or None
        Sample period of a discrete (zero-order-hold) design [s]; None if continuous.
    """

    model: LinearModel
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    dt: float | None = None

    @property
    def stable(self) -> bool:
        """True if every closed-loop pole is strictly stable (left half plane, or inside
        the unit circle for a discrete design)."""
        if self.dt is None:
            return bool(np.all(self.poles.real < 0.0))
        return bool(np.all(np.abs(self.poles) < 1.0))

    @property
    def continuous_poles(self) -> np.ndarray:
        """The poles as continuous-time equivalents [1/s] (``log(z) / dt`` if discrete)."""
        if self.dt is None:
            return self.poles
        return np.log(self.poles.astype(complex)) / self.dt


class SolutionCache(Protocol):
    """Riccati solutions kept between calls, by :func:`solution_key`.

    ``load`` returns the arrays saved under ``key``, or None when there are none (or
    they cannot be read); ``save`` keeps them and may fail silently. ``reject`` is told
    when the arrays ``load`` gave do not solve their equation (``why``, one line); they
    are solved again and saved over right after.
    """

    def load(self, key: str) -> Mapping[str, np.ndarray] | None: ...

    def save(self, key: str, arrays: Mapping[str, np.ndarray]) -> None: ...

    def reject(self, key: str, why: str) -> None: ...


_NAME_RUN = re.compile(r"[-_.]+")


def _installed_versions(dists: tuple[str, ...]) -> dict[str, str | None] | None:
    """The versions of ``dists`` as ``importlib.metadata`` finds them (the first
    ``NAME-VERSION.dist-info`` folder along ``sys.path``; None: not installed), read
    from the folder names alone; None where that is not certain (a zip, file or egg
    on ``sys.path``, an ``.egg-info``, a folder name without a version), so that the
    caller asks ``importlib.metadata`` (whose import, email and zipfile included,
    costs about 30 ms of start-up)."""

    def norm(name: str) -> str:
        return _NAME_RUN.sub("_", name).lower()

    found: dict[str, str | None] = {}
    wanted = {norm(d): d for d in dists}
    for entry in sys.path:
        if not isinstance(entry, str):
            continue  # importlib.metadata looks only at strings too
        if entry.lower().endswith(".egg"):
            return None  # an egg's EGG-INFO: importlib.metadata reads inside
        try:
            names = os.listdir(entry or ".")
        except NotADirectoryError:
            return None  # a zip archive or egg: importlib.metadata reads inside
        except OSError:
            continue  # missing or unreadable: importlib.metadata skips it too
        for name in names:
            low = name.lower()
            if not low.endswith((".dist-info", ".egg-info")):
                continue
            stem = name.rpartition(".")[0]
            dist = wanted.get(norm(stem.partition("-")[0]))
            if dist is None or dist in found:
                continue
            if not low.endswith(".dist-info") or "-" not in stem:
                return None
            found[dist] = stem.partition("-")[2]
    return {d: found.get(d) for d in dists}


_DISTS = ("control", "slycot", "scipy", "numpy")  # whose versions key the designs' cache


def _library_versions() -> str:
    fast = _installed_versions(_DISTS)
    if fast is not None:
        return ";".join(f"{d}={fast[d] or 'none'}" for d in _DISTS)
    from importlib import metadata

    out = []
    for dist in _DISTS:
        try:
            out.append(f"{dist}={metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            out.append(f"{dist}=none")
    return ";".join(out)


_VERSIONS: list[str] = []  # filled once per process by solution_key


def solution_key(kind: str, arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 hex digest of a Riccati solve: ``kind`` (``"lqr"``, ``"dlqr"``, or the
    observer's ``"kalman"``), each
    input array (name, dtype, shape, bytes) and the versions of python-control, slycot,
    scipy and numpy.

    >>> z = {"A": np.zeros((1, 1))}
    >>> k = solution_key("lqr", z)
    >>> k == solution_key("lqr", z), k == solution_key("dlqr", z)
    (True, False)
    """
    if not _VERSIONS:
        _VERSIONS.append(_library_versions())
    h = hashlib.sha256(f"flypend-riccati-2;{kind};{_VERSIONS[0]}".encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name], dtype=float)
        h.update(f";{name};{a.dtype.str};{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


#: Relative tolerance of the checks of a cached solution, against the size of the terms
#: of its equation. A genuine solve leaves a residual at rounding level, about
#: (n + m) eps of the terms (at most 22 eps measured on every design of this project);
#: an entry for another equation, or with gains scaled, leaves one of the order of the
#: terms. sqrt(eps) sits between the two, eight decimal digits from each.
CHECK_TOL = math.sqrt(float(np.finfo(float).eps))


def _small(err: np.ndarray, scale: np.ndarray, factor: float = 1.0) -> bool:
    """``||err|| <= CHECK_TOL * factor * ||scale||`` (Frobenius norms)."""
    return bool(np.linalg.norm(err) <= CHECK_TOL * factor * np.linalg.norm(scale))


def _form(arrays: Mapping[str, np.ndarray], shapes: Mapping[str, tuple[int, ...]]) -> str | None:
    """Why ``arrays`` do not have ``shapes`` or finite values (None if they do)."""
    for name, shape in shapes.items():
        a = arrays[name]
        if a.shape != shape:
            return f"{name} has shape {a.shape}, not {shape}"
        if not np.all(np.isfinite(a)):
            return f"{name} is not finite"
    return None


def care_defect(A, B, Q, R, K, S) -> str | None:  # noqa: ANN001
    """Why ``(K, S)`` is not the stabilising solution of the continuous LQR of
    ``(A, B, Q, R)``, or None if it is (to rounding level).

    Checked: shapes and finite values; ``S`` symmetric; the residual of the CARE
    ``A^T S + S A - S B R^-1 B^T S + Q`` against the sum of its terms' magnitudes;
    ``K = R^-1 B^T S`` against ``|R^-1| |B^T| |S|`` times cond(R) (how much solving
    with R may amplify rounding); every pole of ``A - B K`` with a negative real part.
    Tolerance :data:`CHECK_TOL`. numpy only.

    >>> A, B, Q, R = np.zeros((1, 1)), np.eye(1), np.eye(1), np.eye(1)
    >>> care_defect(A, B, Q, R, np.eye(1), np.eye(1)) is None  # S = sqrt(QR), K = S/R
    True
    >>> care_defect(A, B, Q, R, 20 * np.eye(1), np.eye(1))
    'K is not R^-1 B^T S (off by 19 of 1)'
    """
    n, m = B.shape
    why = _form({"K": K, "S": S}, {"K": (m, n), "S": (n, n)})
    if why is not None:
        return why
    if not _small(S - S.T, S):
        return "S is not symmetric"
    Rinv = np.linalg.inv(R)
    SB = S @ B
    res = A.T @ S + S @ A - SB @ Rinv @ SB.T + Q
    terms = abs(A.T) @ abs(S) + abs(S) @ abs(A) + abs(SB) @ abs(Rinv) @ abs(SB.T) + abs(Q)
    if not _small(res, terms, np.linalg.cond(R)):
        return _off("the CARE residual", res, terms)
    err = K - Rinv @ SB.T
    if not _small(err, abs(Rinv) @ abs(B.T) @ abs(S), np.linalg.cond(R)):
        return _off("K is not R^-1 B^T S", err, Rinv @ SB.T)
    poles = np.linalg.eigvals(A - B @ K)
    if not np.all(poles.real < 0.0):
        return f"the closed loop is not stable (largest real part {poles.real.max():.3g})"
    return None


def dare_defect(A, B, Q, R, N, S, K=None) -> str | None:  # noqa: ANN001
    """Why ``S`` (and ``K``, if given) is not the stabilising solution of the discrete
    LQR of ``(A, B, Q, R)`` with cross weight ``N``, or None if it is.

    Checked as :func:`care_defect`, on the DARE ``A^T S A - S - X G^-1 X^T + Q`` with
    ``G = R + B^T S B`` and ``X = A^T S B + N``, and ``K = G^-1 X^T`` against
    ``|G^-1| |X^T|`` times cond(G); every pole of ``A - B K`` inside the unit circle.
    Without ``K`` only ``S`` is checked (the Kalman filter's DARE is this one with
    ``A^T``, ``C^T`` for ``A``, ``B``; its gain is checked where it is defined).
    """
    n, m = B.shape
    arrays = {"S": S} if K is None else {"S": S, "K": K}
    why = _form(arrays, {"S": (n, n)} if K is None else {"S": (n, n), "K": (m, n)})
    if why is not None:
        return why
    if not _small(S - S.T, S):
        return "S is not symmetric"
    G = R + B.T @ S @ B
    Ginv = np.linalg.inv(G)
    X = A.T @ S @ B + N
    res = A.T @ S @ A - S - X @ Ginv @ X.T + Q
    terms = abs(A.T) @ abs(S) @ abs(A) + abs(S) + abs(X) @ abs(Ginv) @ abs(X.T) + abs(Q)
    if not _small(res, terms, np.linalg.cond(G)):
        return _off("the DARE residual", res, terms)
    if K is None:
        return None
    err = K - Ginv @ X.T
    if not _small(err, abs(Ginv) @ abs(X.T), np.linalg.cond(G)):
        return _off("K is not G^-1 X^T", err, Ginv @ X.T)
    poles = np.abs(np.linalg.eigvals(A - B @ K))
    if not np.all(poles < 1.0):
        return f"the closed loop is not stable (largest |pole| {poles.max():.3g})"
    return None


def _off(what: str, err: np.ndarray, ref: np.ndarray) -> str:
    return f"{what} (off by {np.linalg.norm(err):.3g} of {np.linalg.norm(ref):.3g})"


def cached_solution(
    cache: SolutionCache,
    key: str,
    names: tuple[str, ...],
    defect: Callable[..., str | None],
) -> tuple[np.ndarray, ...] | None:
    """The arrays ``names`` saved in ``cache`` under ``key`` (as float copies) if
    ``defect(*arrays)`` finds nothing wrong (returns None); else None, and
    ``cache.reject`` is told why (a missing or unreadable array included)."""
    hit = cache.load(key)
    if hit is None:
        return None
    try:
        arrays = tuple(np.array(hit[n], dtype=float) for n in names)
        why = defect(*arrays)
    except KeyError as exc:
        why = f"no array {exc}"
    except (TypeError, ValueError, np.linalg.LinAlgError) as exc:
        why = f"unreadable arrays ({exc})"
    if why is None:
        return arrays
    cache.reject(key, why)
    return None


def _solve(
    kind: str,
    inputs: Mapping[str, np.ndarray],
    solve: Callable[[], tuple[np.ndarray, np.ndarray]],
    cache: SolutionCache | None,
    defect: Callable[[np.ndarray, np.ndarray], str | None],
) -> tuple[np.ndarray, np.ndarray]:
    """``(K, S)`` from ``cache`` when its entry passes ``defect(K, S)`` (None: no
    defect), else from ``solve``; a solution that passes is saved."""
    if cache is None:
        return solve()
    key = solution_key(kind, inputs)
    hit = cached_solution(cache, key, ("K", "S"), defect)
    if hit is not None:
        return hit
    K, S = (np.asarray(a, dtype=float) for a in solve())
    if defect(K, S) is None:  # so that no process finds an entry that fails
        cache.save(key, {"K": K, "S": S})
    return K, S


def lqr_design(
    model: LinearModel, Q: np.ndarray, R: np.ndarray, *, cache: SolutionCache | None = None
) -> LqrDesign:
    """Infinite-horizon continuous LQR for ``model`` with weights ``Q`` and ``R``.

    ``cache`` keeps the Riccati solution between processes (see :class:`SolutionCache`).

    Raises
    ------
    ValueError
        If the weights have the wrong shape, are not symmetric, Q is not positive
        semidefinite or R is not positive definite.
    NoDesignError
        If the problem has no stabilising solution (e.g. an uncontrollable unstable mode
        or an unobservable mode on the imaginary axis), or the result is not strictly
        stable.
    """
    Q, R = _check_weights(model, Q, R)

    def solve():
        import control

        K, S, _ = control.lqr(model.A, model.B, Q, R)
        return K, S

    try:
        K, S = _solve(
            "lqr",
            {"A": model.A, "B": model.B, "Q": Q, "R": R},
            solve,
            cache,
            lambda K, S: care_defect(model.A, model.B, Q, R, K, S),
        )
    except Exception as exc:  # python-control/slycot raise several types
        raise NoDesignError(
            f"LQR for states {model.states} has no stabilising solution: {exc}"
        ) from None
    return _finish(model, Q, R, K, S, model.A, model.B, None)


def _check_weights(model: LinearModel, Q, R) -> tuple[np.ndarray, np.ndarray]:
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
    return Q, R


def _finish(model, Q, R, K, S, A, B, dt) -> LqrDesign:
    K = np.asarray(K, dtype=float)
    S = np.asarray(S, dtype=float)
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(S))):
        raise NoDesignError(f"LQR for states {model.states} gave a non-finite gain")
    poles = np.linalg.eigvals(A - B @ K)
    for arr in (Q, R, K, S, poles):
        arr.setflags(write=False)
    design = LqrDesign(model=model, Q=Q, R=R, K=K, S=S, poles=poles, dt=dt)
    if not design.stable:
        raise NoDesignError(
            f"LQR for states {model.states} is not strictly stable: poles {poles}; "
            "the tuning leaves a marginal mode"
        )
    return design


def discretize(
    model: LinearModel, Q: np.ndarray, R: np.ndarray, dt: float
) -> tuple[np.ndarray, ...]:
    """Zero-order-hold discretisation of ``model`` and of the cost ``int(x'Qx + u'Ru)``.

    Van Loan's method on the augmented generator ``[[A, B], [0, 0]]``: the inputs are
    held constant over each period ``dt`` [s], and the cost over one period is
    ``x_k' Qd x_k + 2 x_k' N u_k + u_k' Rd u_k`` exactly.

    Returns
    -------
    Phi, Gamma, Qd, Rd, N : ndarray
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"sample period must be > 0 s, got {dt!r}")
    import scipy.linalg

    n, m = model.B.shape
    Ab = np.zeros((n + m, n + m))
    Ab[:n, :n] = model.A
    Ab[:n, n:] = model.B
    Qb = scipy.linalg.block_diag(Q, R)
    big = np.zeros((2 * (n + m), 2 * (n + m)))
    big[: n + m, : n + m] = -Ab.T
    big[: n + m, n + m :] = Qb
    big[n + m :, n + m :] = Ab
    F = scipy.linalg.expm(big * dt)
    F22 = F[n + m :, n + m :]
    W = F22.T @ F[: n + m, n + m :]
    W = 0.5 * (W + W.T)
    return F22[:n, :n], F22[:n, n:], W[:n, :n], W[n:, n:], W[:n, n:]


def dlqr_design(
    model: LinearModel,
    Q: np.ndarray,
    R: np.ndarray,
    dt: float,
    *,
    cache: SolutionCache | None = None,
) -> LqrDesign:
    """Sampled-data LQR: the continuous cost ``(Q, R)`` minimised over inputs held for
    ``dt`` [s] (zero-order hold), via :func:`discretize` and ``control.dlqr``.

    The law is ``u~_k = -K x~_k`` with ``x~_k`` the state when the input starts to act
    (the controller predicts it over the known latency). As ``dt -> 0`` the gain tends
    to :func:`lqr_design`'s. ``poles`` are the eigenvalues of ``Phi - Gamma K``.

    Raises
    ------
    ValueError
        As :func:`lqr_design`.
    """
    Q, R = _check_weights(model, Q, R)
    Phi, Gamma, Qd, Rd, N = discretize(model, Q, R, dt)

    def solve():
        import control

        K, S, _ = control.dlqr(Phi, Gamma, Qd, Rd, N)
        return K, S

    inputs = {"Phi": Phi, "Gamma": Gamma, "Qd": Qd, "Rd": Rd, "N": N}
    try:
        K, S = _solve(
            "dlqr", inputs, solve, cache, lambda K, S: dare_defect(Phi, Gamma, Qd, Rd, N, S, K)
        )
    except Exception as exc:
        raise NoDesignError(
            f"discrete LQR for states {model.states} has no stabilising solution: {exc}"
        ) from None
    return _finish(model, Q, R, K, S, Phi, Gamma, float(dt))


def _design(model: LinearModel, Q, R, dt: float | None, cache: SolutionCache | None) -> LqrDesign:
    if dt is None:
        return lqr_design(model, Q, R, cache=cache)
    return dlqr_design(model, Q, R, dt, cache=cache)


def with_input_lag(model: LinearModel, tau: float) -> LinearModel:
    """A one-input ``model`` whose input acts through a first-order lag ``tau`` [s].

    The acting input becomes a state ``<input>_act`` (appended last), ``x' = A x + B
    u_act``, ``u_act' = (u - u_act) / tau``: the on-board rate (or thrust) loop of the
    vehicle (paper II-A). ``tau = 0`` returns ``model`` itself.
    """
    if tau == 0.0:
        return model
    if not (tau > 0.0 and np.isfinite(tau)):
        raise ValueError(f"lag time constant must be >= 0 s, got {tau!r}")
    n, m = model.B.shape
    if m != 1:
        raise ValueError(f"with_input_lag takes a one-input model, got inputs {model.inputs}")
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = model.A
    A[:n, n] = model.B[:, 0]
    A[n, n] = -1.0 / tau
    B = np.zeros((n + 1, 1))
    B[n, 0] = 1.0 / tau
    return LinearModel(A, B, model.states + (f"{model.inputs[0]}_act",), model.inputs)


def with_integrals(model: LinearModel, states: tuple[str, ...]) -> LinearModel:
    """``model`` augmented with one integrator per name in ``states``: a new state
    ``<name>_int`` with ``<name>_int' = <name>`` [m s], appended after the others."""
    n, m = model.B.shape
    k = len(states)
    A = np.zeros((n + k, n + k))
    A[:n, :n] = model.A
    B = np.zeros((n + k, m))
    B[:n] = model.B
    for j, name in enumerate(states):
        A[n + j, model.states.index(name)] = 1.0
    names = model.states + tuple(f"{s}_int" for s in states)
    return LinearModel(A, B, names, model.inputs)


def circle_integral_model(model: LinearModel, omega: float) -> LinearModel:
    """The circle model with integrals of the position error in O and in C.

    States appended: ``u_int, v_int, w_int``, the integral of the error in O seen in C,
    and ``u_cint, v_cint``, the integrals of u~ and v~ in C. With ``i_O' = e_O`` and
    ``i_C = Rz(-Omega t) i_O`` (so ``e_C = Rz(-Omega t) e_O``): ``iu' = u~ + Omega iv``,
    ``iv' = v~ - Omega iu``, ``iw' = w~``. A constant inertial offset (which C sees as a
    rotation at Omega) drives the ``(iu, iv)`` pair at its own frequency, so their poles
    at ``+-j Omega`` in C remove it; the C integrals (poles at 0) remove the constant
    errors in C, e.g. the radius error u~.
    """
    aug = with_integrals(model, ("u", "v", "w", "u", "v"))
    A = np.array(aug.A)
    n = len(model.states)
    A[n, n + 1] = omega
    A[n + 1, n] = -omega
    names = model.states + ("u_int", "v_int", "w_int", "u_cint", "v_cint")
    return LinearModel(A, np.array(aug.B), names, aug.inputs)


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


def hover_design(
    plant: PlantModel | None = None,
    tuning: HoverTuning | None = None,
    *,
    integral: IntegralTuning | None = None,
    dt: float | None = None,
    cache: SolutionCache | None = None,
) -> HoverDesign:
    """Return the hover designs for ``plant`` with the ratios in ``tuning``.

    With ``integral``, the balancing designs x, y, z get the states ``x_int``, ``y_int``,
    ``z_int`` (last), weighted with ``integral.hover_ratio`` / ``vertical_ratio``; the
    position hold stays without. With ``dt`` [s], every design is the sampled-data LQR
    at that period (:func:`dlqr_design`) of the model with the on-board lags
    ``plant.tau_rate`` (lateral, hold) and ``plant.tau_thrust`` (vertical) as states
    ``<input>_act`` (:func:`with_input_lag`), placed before the integrals. Designs are
    cached per argument set, all frozen; their arrays are read-only. ``cache`` keeps the
    Riccati solutions between processes (:class:`SolutionCache`).
    """
    return _hover_design(
        plant or PlantModel(),
        tuning or HoverTuning(),
        integral,
        None if dt is None else float(dt),
        cache,
    )


@functools.lru_cache(maxsize=64)
def _hover_design(
    plant: PlantModel,
    tuning: HoverTuning,
    integral: IntegralTuning | None,
    dt: float | None,
    cache: SolutionCache | None,
) -> HoverDesign:
    one = np.eye(1)
    mx, my = hover_lateral_x(plant), hover_lateral_y(plant)
    mz = hover_vertical(plant)
    hx, hy = hold_lateral_x(plant), hold_lateral_y(plant)
    if dt is not None:  # the sampled-data designs know the on-board lags too
        mx, my, hx, hy = (with_input_lag(m, plant.tau_rate) for m in (mx, my, hx, hy))
        mz = with_input_lag(mz, plant.tau_thrust)
    wx, wy = {"x": tuning.lateral_ratio}, {"y": tuning.lateral_ratio}
    wz = {"z": tuning.vertical_ratio}
    if integral is not None:
        mx, my, mz = (with_integrals(m, (n,)) for m, n in ((mx, "x"), (my, "y"), (mz, "z")))
        wx["x_int"] = wy["y_int"] = integral.hover_ratio
        wz["z_int"] = integral.vertical_ratio
    return HoverDesign(
        x=_design(mx, _position_weight(mx, wx), one, dt, cache),
        y=_design(my, _position_weight(my, wy), one, dt, cache),
        z=_design(mz, _position_weight(mz, wz), one, dt, cache),
        hold_x=_design(hx, _position_weight(hx, {"x": tuning.hold_ratio}), one, dt, cache),
        hold_y=_design(hy, _position_weight(hy, {"y": tuning.hold_ratio}), one, dt, cache),
    )


def circle_design(
    nominal: CircleNominal,
    tuning: CircleTuning | None = None,
    *,
    integral: IntegralTuning | None = None,
    dt: float | None = None,
    cache: SolutionCache | None = None,
) -> LqrDesign:
    """Return the coupled circle design (V-B) about ``nominal``.

    ``Q`` weights u~ and v~ with ``horizontal_ratio`` and w~ with ``vertical_ratio``;
    ``R = diag(1, 1, thrust_weight)`` on (mu', nu', a~). With ``integral`` the model is
    :func:`circle_integral_model` (states ``u_int v_int w_int u_cint v_cint`` last: the
    O-frame error integrals seen in C, then the C-frame integrals of u~, v~) with weights
    ``integral.circle_ratio`` (horizontal) and ``integral.vertical_ratio`` (w). With
    ``dt`` the design is sampled-data (:func:`dlqr_design`). Cached per argument set;
    the arrays are read-only. ``cache`` as in :func:`hover_design`.
    """
    return _circle_design(
        nominal, tuning or CircleTuning(), integral, None if dt is None else float(dt), cache
    )


@functools.lru_cache(maxsize=64)
def _circle_design(
    nominal: CircleNominal,
    tuning: CircleTuning,
    integral: IntegralTuning | None,
    dt: float | None,
    cache: SolutionCache | None,
) -> LqrDesign:
    model = circle_model(nominal)
    w = {"u": tuning.horizontal_ratio, "v": tuning.horizontal_ratio, "w": tuning.vertical_ratio}
    if integral is not None:
        model = circle_integral_model(model, nominal.omega)
        w |= {
            "u_int": integral.circle_ratio,
            "v_int": integral.circle_ratio,
            "w_int": integral.vertical_ratio,
            "u_cint": integral.circle_ratio,
            "v_cint": integral.circle_ratio,
        }
    Q = _position_weight(model, w)
    R = np.diag([1.0, 1.0, tuning.thrust_weight])
    return _design(model, Q, R, dt, cache)
