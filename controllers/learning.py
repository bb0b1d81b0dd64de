"""Iterative learning control on the circle (beyond the paper; its Section VII proposes it).

The circle's errors repeat every lap, so a feed-forward correction of the nominal
inputs (mu', nu', a) can be learned lap by lap. The correction is a Fourier series in
the circle phase ``eta``,

    u_ff(eta) = Re sum_{k=0..H} U_k exp(j k eta),

whose truncation at the harmonic H is the Q-filter (nothing faster is ever learned,
so noise and non-repeating transients are not fed forward). During lap ``j`` the
measured position errors (u~, v~, w~) in C are projected on the same harmonics, E_k.
At the end of the lap

    U_k <- (1 - forgetting) U_k - gain * G_k^+ E_k,

with ``G_k`` the closed loop's frequency response from the feed-forward to (u, v, w)
at ``k Omega`` (continuous design) or at ``exp(j k Omega dt)`` (discrete design),
computed from the LQR design once, and ``G_k^+`` its (regularised) inverse. This is
model-inverse ILC in the frequency domain: with an exact model and gain 1 a repeating
error would vanish after one lap; with gain 0.5 it halves each lap.

Per step the learner costs a handful of complex multiplications (no numpy).
"""

from __future__ import annotations

import cmath
import math

import numpy as np

from .lqr import LqrDesign
from .params import LearningTuning

__all__ = ["LapLearner", "closed_loop_response"]

_TWO_PI = 2.0 * math.pi


def closed_loop_response(design: LqrDesign, frequency: float) -> np.ndarray:
    """Response of (u, v, w) to an input added to ``u = -K x``, at ``frequency`` [rad/s].

    Returns the complex (3, 3) matrix ``C (s I - (A - B K))^-1 B``, ``s = j frequency``
    (continuous design) or ``C (z I - (Phi - Gamma K))^-1 Gamma``, ``z = exp(j frequency
    dt)`` (discrete design).
    """
    model = design.model
    rows = [model.states.index(n) for n in ("u", "v", "w")]
    n = len(model.states)
    if design.dt is None:
        A, B, s = model.A, model.B, 1j * frequency
    else:
        from .lqr import discretize

        A, B, *_ = discretize(model, design.Q, design.R, design.dt)
        s = cmath.exp(1j * frequency * design.dt)
    Acl = A - B @ design.K
    G = np.linalg.solve(s * np.eye(n) - Acl, B.astype(complex))
    return G[rows]


class LapLearner:
    """Learns the circle's feed-forward correction lap by lap.

    Parameters
    ----------
    design : LqrDesign
        The circle design in use (states include u, v, w; inputs mu', nu', a).
    omega : float
        Circle rate Omega [rad/s].
    tuning : LearningTuning
    """

    def __init__(self, design: LqrDesign, omega: float, tuning: LearningTuning) -> None:
        self.tuning = tuning
        self.omega = float(omega)
        self.harmonics = tuning.harmonics
        inverses = []
        for k in range(tuning.harmonics + 1):
            G = closed_loop_response(design, k * self.omega)
            if k == 0:
                G = G.real
            # regularised inverse: (G^H G + eps I)^-1 G^H, eps relative to the largest gain
            eps = 1e-4 * float(np.linalg.norm(G, 2)) ** 2
            Gi = np.linalg.solve(G.conj().T @ G + eps * np.eye(3), G.conj().T)
            inverses.append(tuple(tuple(complex(v) for v in row) for row in Gi))
        self._inv = inverses
        cap = tuning.max_correction
        self._clip = (cap, cap, 10.0 * cap)
        self.reset()

    def reset(self) -> None:
        """Forget the learned correction and the lap statistics."""
        n = self.harmonics + 1
        self._U = [[0j, 0j, 0j] for _ in range(n)]
        self._E = [[0j, 0j, 0j] for _ in range(n)]
        self._count = 0
        self._sq = 0.0
        self._lap = None
        self.lap_rms: list[float] = []
        """RMS of the 3-D position error (u~, v~, w~) over each completed lap [m]."""

    @property
    def laps(self) -> int:
        """Number of completed laps."""
        return len(self.lap_rms)

    def coefficients(self) -> list[tuple[complex, complex, complex]]:
        """The learned U_k (mu', nu', a) for k = 0..H."""
        return [tuple(u) for u in self._U]  # type: ignore[misc]

    def correction(self, eta: float) -> tuple[float, float, float]:
        """Feed-forward (d mu', d nu', d a) at phase ``eta`` [rad] ([rad/s], [m/s^2])."""
        U = self._U
        c0, c1, c2 = U[0][0].real, U[0][1].real, U[0][2].real
        if self.harmonics:
            z = complex(math.cos(eta), math.sin(eta))
            zk = z
            for k in range(1, self.harmonics + 1):
                u = U[k]
                c0 += (u[0] * zk).real
                c1 += (u[1] * zk).real
                c2 += (u[2] * zk).real
                zk *= z
        return c0, c1, c2

    def record(self, eta: float, eu: float, ev: float, ew: float) -> bool:
        """Take one error sample (u~, v~, w~) [m] at phase ``eta`` [rad] (eta >= 0,
        increasing). Returns True if a lap was completed and the correction updated."""
        lap = int(eta // _TWO_PI)
        done = False
        if self._lap is None:
            self._lap = lap
        elif lap != self._lap:
            self._end_lap()
            self._lap = lap
            done = True
        E = self._E
        E[0][0] += eu
        E[0][1] += ev
        E[0][2] += ew
        if self.harmonics:
            z = complex(math.cos(eta), -math.sin(eta))
            zk = z
            for k in range(1, self.harmonics + 1):
                e = E[k]
                e[0] += eu * zk
                e[1] += ev * zk
                e[2] += ew * zk
                zk *= z
        self._count += 1
        self._sq += eu * eu + ev * ev + ew * ew
        return done

    def _end_lap(self) -> None:
        n = self._count
        if n == 0:
            return
        self.lap_rms.append(math.sqrt(self._sq / n))
        learn = len(self.lap_rms) > self.tuning.skip_laps
        keep = 1.0 - self.tuning.forgetting
        gain = self.tuning.gain
        for k, (e, u, Gi) in enumerate(zip(self._E, self._U, self._inv, strict=True)):
            scale = (1.0 if k == 0 else 2.0) / n  # Fourier coefficient of a real signal
            if learn:
                for i in range(3):
                    row = Gi[i]
                    du = (row[0] * e[0] + row[1] * e[1] + row[2] * e[2]) * scale
                    v = keep * u[i] - gain * du
                    if k == 0:
                        v = complex(v.real, 0.0)
                    cap = self._clip[i]
                    mag = abs(v)
                    u[i] = v * (cap / mag) if mag > cap else v
            e[0] = e[1] = e[2] = 0j
        self._count = 0
        self._sq = 0.0
