"""
What a real rig's sensors give: quantised encoder angles, noise, estimated rates.

The TRMS measures both angles with incremental encoders; rates are not measured, they are
estimated from angle differences. Simulated runs use the same path so that controllers see
what they would see on hardware.

Everything also runs on lanes (``trms_afc.lanes``): angles of shape (N,), and a ``Sensor``
built with a sequence of N seeds, one noise stream per lane.
"""

from dataclasses import dataclass
import math
from typing import Sequence
from typing import Union

import numpy as np

from trms_afc.base.fields import check
from trms_afc.base.fields import ranged
from trms_afc.base.jit import kernel
from trms_afc.base.lanes import NoiseStream
from trms_afc.base.lanes import seed_streams


@dataclass
class SensingParams:
    """Sensor model of one rig (both axes)."""

    ideal: bool = ranged(False, None, None, 'exact angles and rates instead of the encoder model')
    counts_per_rev: int = ranged(4096, 16, 16777216,
                                 'encoder counts per revolution (after quadrature)')
    noise_std: float = ranged(3e-4, 0.0, 0.1, 'angle jitter before quantisation [rad]')
    velocity_cutoff_hz: float = ranged(25.0, 0.1, 1000.0,
                                       'low-pass cutoff of the rate estimate [Hz]')

    def validate(self) -> None:
        """Raise ValueError naming the bad field."""
        check(self, 'sensing')

    @property
    def resolution(self) -> float:
        """One encoder count [rad]."""
        return 2.0 * math.pi / self.counts_per_rev


def quantise(angle: float, resolution: float) -> float:
    """Angle as an encoder reports it: a whole number of counts (truncation toward -inf)."""
    if isinstance(angle, np.ndarray):
        a = np.ascontiguousarray(angle, dtype=float).ravel()
        return encoder_lanes(a, np.zeros_like(a), 0.0, float(resolution)).reshape(angle.shape)
    return float(encoder_angle(float(angle), 0.0, 0.0, float(resolution)))


@kernel
def encoder_angle(angle, z, noise_std, resolution):
    """Return ``angle`` with jitter ``z * noise_std`` (if > 0), quantised (``quantise``)."""
    if noise_std > 0.0:
        angle = angle + z * noise_std
    return np.floor(angle / resolution) * resolution


@kernel
def encoder_lanes(angle, z, noise_std, resolution):
    """Return ``encoder_angle`` of every lane (N,)."""
    out = np.empty(angle.shape[0])
    for j in range(angle.shape[0]):
        out[j] = encoder_angle(angle[j], z[j], noise_std, resolution)
    return out


@kernel
def rate_step(history, j, angle, dt, time_constant):
    """
    Feed lane ``j`` of ``history`` (2, N: last angle, rate) one sample; return the rate.

    Backward difference through a first-order low pass with the measured ``dt``, so late or
    skipped samples do not bias it. A non-finite angle is ignored; a last angle of NaN means
    no history yet (and a ``dt`` <= 0 only takes the angle).
    """
    if not math.isfinite(angle):
        return history[1, j]
    last = history[0, j]
    if last != last or not dt > 0.0:
        history[0, j] = angle
        return history[1, j]
    raw = (angle - last) / dt
    alpha = dt / (time_constant + dt)
    rate = history[1, j] + alpha * (raw - history[1, j])
    history[0, j] = angle
    history[1, j] = rate
    return rate


@kernel
def rate_lanes(history, angle, dt, time_constant):
    """Feed every lane (``rate_step``); return the rates (N,)."""
    out = np.empty(history.shape[1])
    for j in range(history.shape[1]):
        out[j] = rate_step(history, j, angle[j], dt, time_constant[j])
    return out


class RateEstimator:
    """
    Rate from successive angles (``rate_step``): one rig, or ``lanes`` of them.

    ``cutoff_hz`` may be one per lane (an (N,) array).
    """

    def __init__(self, cutoff_hz, lanes: int = None, values: np.ndarray = None,
                 time_constants: np.ndarray = None):
        """
        Estimate one rig's rate, or ``lanes`` of them.

        ``values`` (2, N) and ``time_constants`` (N,) may be given: views into the state an
        axis keeps in one buffer (``ControllerAxis``); they are (re)set here.
        """
        if lanes is None and isinstance(cutoff_hz, np.ndarray):
            lanes = cutoff_hz.size
        self.lanes = lanes
        n = lanes or 1
        self.cutoff_hz = cutoff_hz
        self.time_constant = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.time_constants = np.empty(n) if time_constants is None else time_constants
        self.time_constants[:] = self.time_constant
        # The kernels' state: last angle, rate.
        self.values = np.zeros((2, n)) if values is None else values
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self.values[0] = math.nan
        self.values[1] = 0.0

    @property
    def rate(self):
        """Return the last rate estimate (a float, or (N,) for lanes)."""
        return float(self.values[1, 0]) if self.lanes is None else self.values[1].copy()

    def update(self, angle, dt: float):
        """Feed one angle sample taken ``dt`` [s] after the previous one; return the rate."""
        if self.lanes is None:
            # A float is one rig (the driver's every tick: np.ndim costs more than the step).
            if isinstance(angle, float) or np.ndim(angle) == 0:
                return rate_step(self.values, 0, float(angle), float(dt),
                                 self.time_constants[0])
            self.__init__(self.cutoff_hz, lanes=np.size(angle))   # lanes from the first sample
        return rate_lanes(self.values, np.asarray(angle, dtype=float), float(dt),
                          self.time_constants)


class Sensor:
    """
    Both axes' sensing: ``measure(pitch, pitch_rate, yaw, yaw_rate, dt)``.

    ``seed`` is an int (one rig, float angles) or a sequence of N ints (N lanes, angles of
    shape (N,); lane i draws the noise a one-rig Sensor with ``seed[i]`` would).
    """

    def __init__(self, params: SensingParams = None, seed: Union[int, Sequence[int]] = 0):
        self.params = params or SensingParams()
        self.params.validate()
        generators, self.lanes = seed_streams(seed, 7919)
        self._noise = NoiseStream(generators, self.lanes, 2)
        self._rates = (RateEstimator(self.params.velocity_cutoff_hz, lanes=self.lanes),
                       RateEstimator(self.params.velocity_cutoff_hz, lanes=self.lanes))

    @property
    def rates(self):
        """Return the rate estimators of pitch and yaw."""
        return self._rates

    @property
    def noise(self) -> NoiseStream:
        """Return the encoder jitter stream (two draws a sample: pitch, yaw)."""
        return self._noise

    def measure(self, pitch: float, pitch_rate: float, yaw: float, yaw_rate: float,
                dt: float):
        """Return (pitch, pitch_rate, yaw, yaw_rate) as the rig would report them."""
        p = self.params
        if p.ideal:
            return pitch, pitch_rate, yaw, yaw_rate
        z = self._noise.next() if p.noise_std > 0.0 else (0.0, 0.0)
        if self.lanes is None:
            pitch_m = encoder_angle(float(pitch), z[0], p.noise_std, p.resolution)
            yaw_m = encoder_angle(float(yaw), z[1], p.noise_std, p.resolution)
        else:
            n = self.lanes
            zp, zy, pitch, yaw = (np.ascontiguousarray(np.broadcast_to(
                np.asarray(v, dtype=float), (n,))) for v in (z[0], z[1], pitch, yaw))
            pitch_m = encoder_lanes(pitch, zp, p.noise_std, p.resolution)
            yaw_m = encoder_lanes(yaw, zy, p.noise_std, p.resolution)
        return (pitch_m, self._rates[0].update(pitch_m, dt),
                yaw_m, self._rates[1].update(yaw_m, dt))
