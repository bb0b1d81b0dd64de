"""Motion capture: samples of the plant's pose and pendulum marker, with noise and bias.

The paper's motion-capture system (VI-A) sees the vehicle pose and the pendulum's top
marker at 200 Hz. Here a sample is taken from the FMU outputs, then white Gaussian
noise (position, marker: per axis in O; attitude: a small rotation vector in the
body frame) and an optional constant attitude bias (a body-fixed rotation, the
"errors in the vehicle attitude measurement" of VI-B) are applied.

Quaternions are scalar first ``(w, x, y, z)``, body (FLU) to O (z up).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MocapSampler", "quat_multiply", "rotvec_to_quat"]


def quat_multiply(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    """Hamilton product ``a * b`` of scalar-first quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def rotvec_to_quat(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of the rotation vector ``(vx, vy, vz)`` [rad]."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-12:
        return (1.0, 0.5 * vx, 0.5 * vy, 0.5 * vz)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * vx, k * vy, k * vz)


def _euler_zyx_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


class MocapSampler:
    """Turns FMU outputs into noisy motion-capture measurements.

    Parameters
    ----------
    index : mapping of str to int
        Position of each FMU output in the array given to :meth:`sample`.
    position_noise_m, attitude_noise_rad, marker_noise_m : float
        One standard deviation of the white noise [m, rad, m].
    attitude_bias_rad : tuple of 3 float
        Constant body-fixed attitude error (roll, pitch, yaw) [rad]; zeros for none.
    seed : numpy.random.SeedSequence or int
        Seed of the noise stream.
    capacity : int
        Samples per run; the noise is drawn in one block at :meth:`reset`.
    """

    def __init__(
        self,
        index: dict[str, int],
        *,
        position_noise_m: float,
        attitude_noise_rad: float,
        marker_noise_m: float,
        attitude_bias_rad: tuple[float, float, float],
        seed: np.random.SeedSequence | int,
        capacity: int,
    ) -> None:
        self._ip = [index[n] for n in ("x", "y", "z")]
        self._iq = [index[n] for n in ("qw", "qx", "qy", "qz")]
        self._im = [index[n] for n in ("tip_x", "tip_y", "tip_z")]
        self._sigma = np.repeat([position_noise_m, attitude_noise_rad, marker_noise_m], 3)
        self._bias = _euler_zyx_to_quat(*attitude_bias_rad)
        self._capacity = int(capacity)
        self.reset(seed)

    def reset(self, seed: np.random.SeedSequence | int) -> None:
        """Draw a new noise block from ``seed`` and restart at its first sample."""
        rng = np.random.default_rng(seed)
        self._noise = (rng.standard_normal((self._capacity, 9)) * self._sigma).tolist()
        self._k = 0

    def sample(self, outputs: np.ndarray) -> tuple[tuple, tuple, tuple]:
        """Return ``(position, quaternion, marker)`` measured from FMU ``outputs``.

        Units: position and marker [m] in O; quaternion body to O, scalar first.
        """
        if self._k >= self._capacity:
            raise ValueError(f"mocap noise block exhausted after {self._capacity} samples")
        n = self._noise[self._k]
        self._k += 1
        o = outputs
        pos = (o[self._ip[0]] + n[0], o[self._ip[1]] + n[1], o[self._ip[2]] + n[2])
        q = (o[self._iq[0]], o[self._iq[1]], o[self._iq[2]], o[self._iq[3]])
        q = quat_multiply(quat_multiply(q, self._bias), rotvec_to_quat(n[3], n[4], n[5]))
        marker = (o[self._im[0]] + n[6], o[self._im[1]] + n[7], o[self._im[2]] + n[8])
        return pos, q, marker
