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
from typing import TYPE_CHECKING

import numpy as np

from flypend.link.frames import euler_zyx_to_quat

if TYPE_CHECKING:
    from flypend.link.codec import LinkEnd

__all__ = ["MocapSampler", "adjacent", "rotvec_to_quat"]


def rotvec_to_quat(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of the rotation vector ``(vx, vy, vz)`` [rad]."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-12:
        return (1.0, 0.5 * vx, 0.5 * vy, 0.5 * vz)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * vx, k * vy, k * vz)


def adjacent(index: dict[str, int], names: tuple[str, ...]) -> int:
    """Position of ``names[0]`` in an output array where ``names`` lie side by side.

    Raises
    ------
    ValueError
        If the names are not adjacent and in order.
    """
    first = index[names[0]]
    if [index[n] for n in names] != list(range(first, first + len(names))):
        raise ValueError(f"outputs {names} must be adjacent in the output array")
    return first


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
        self._ip = adjacent(index, ("x", "y", "z"))
        self._iq = adjacent(index, ("qw", "qx", "qy", "qz"))
        self._im = adjacent(index, ("tip_x", "tip_y", "tip_z"))
        self._sigma = np.repeat([position_noise_m, attitude_noise_rad, marker_noise_m], 3)
        self._bias = euler_zyx_to_quat(*attitude_bias_rad)
        self._capacity = int(capacity)
        #: What the link's one-call capture reads (LinkEnd.capture_kernel): the output
        #: indices and the block's capacity
        self._cidx = (self._ip, self._iq, self._im, self._capacity)
        self.reset(seed)

    def reset(self, seed: np.random.SeedSequence | int) -> None:
        """Draw a new noise block from ``seed`` and restart at its first sample.

        The attitude error of each sample, ``bias * noise`` as one quaternion, is
        computed here for the whole block, so :meth:`sample` does one product.
        """
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal((self._capacity, 9)) * self._sigma
        rv = noise[:, 3:6]
        angle = np.linalg.norm(rv, axis=1)
        half = 0.5 * angle
        k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
        nw, nx, ny, nz = np.cos(half), k * rv[:, 0], k * rv[:, 1], k * rv[:, 2]
        bw, bx, by, bz = self._bias
        # float64 rows of 10 (position, attitude error, marker), read in place by the C
        # kernel (no Python floats); filled column by column, no stacked temporaries
        out = np.empty((self._capacity, 10))
        out[:, 0:3] = noise[:, 0:3]
        out[:, 3] = bw * nw - bx * nx - by * ny - bz * nz
        out[:, 4] = bw * nx + bx * nw + by * nz - bz * ny
        out[:, 5] = bw * ny - bx * nz + by * nw + bz * nx
        out[:, 6] = bw * nz + bx * ny - by * nx + bz * nw
        out[:, 7:10] = noise[:, 6:9]
        self._noise = out
        self._noise_mv = memoryview(out)  # what the C kernel reads (no numpy buffer export)
        self._k = 0

    def capture(
        self, outputs: np.ndarray | memoryview, end: LinkEnd, time_usec: int, quality: int
    ) -> bytes:
        """The motion-capture datagram of the next sample of ``outputs`` (the float64
        plant outputs, or a memoryview of them: the C kernel reads that faster): the
        ATT_POS_MOCAP and PENDULUM_MARKER frames of :meth:`sample`, packed by ``end`` at
        ``time_usec`` [us] with the marker's ``quality`` (0: lost). In one C call
        (:meth:`~flypend.link.codec.LinkEnd.pack_capture`) when the link's kernel can
        pack it; the same bytes either way."""
        k = self._k
        if k < self._capacity:
            b = end.pack_capture(
                time_usec, outputs, self._ip, self._iq, self._im, self._noise_mv, k, quality
            )
            if b is not None:
                self._k = k + 1
                return b
        pos, quat, marker = self.sample(outputs)
        return end.pack_mocap(time_usec, pos, quat) + end.pack_marker(time_usec, marker, quality)

    def sample(self, outputs: np.ndarray | memoryview) -> tuple[tuple, tuple, tuple]:
        """Return ``(position, quaternion, marker)`` measured from FMU ``outputs`` (a
        float64 array or a memoryview of one).

        Units: position and marker [m] in O; quaternion body to O, scalar first.
        """
        k = self._k
        if k >= self._capacity:
            raise ValueError(f"mocap noise block exhausted after {self._capacity} samples")
        self._k = k + 1
        px, py, pz, ew, ex, ey, ez, mx, my, mz = self._noise[k].tolist()
        ip, iq, im = self._ip, self._iq, self._im
        v = outputs.tolist()
        x, y, z = v[ip : ip + 3]
        w, a, b, c = v[iq : iq + 4]
        tx, ty, tz = v[im : im + 3]
        q = (
            w * ew - a * ex - b * ey - c * ez,
            w * ex + a * ew + b * ez - c * ey,
            w * ey - a * ez + b * ew + c * ex,
            w * ez + a * ey - b * ex + c * ew,
        )
        return (x + px, y + py, z + pz), q, (tx + mx, ty + my, tz + mz)
