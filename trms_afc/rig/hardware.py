"""
What the real rigs' backends share: the contract logic above their I/O.

``HardwareBackend`` implements the ``rig.contract`` contract once (open/close idempotence, arming,
clamping, bounded retries, counters, the ``Reading`` flags) on top of four hooks a concrete
backend provides: ``_connect`` (check everything, then outputs to 0 V), ``_disconnect``
(0 V and release; never raises), ``_sample`` (one attempt at reading the encoder counts)
and ``_apply`` (one attempt at putting voltages out, or nothing if the link sends them with
the next sample). A hook raises ``TransientError`` for what a retry may cure; the base
retries ``HardwareParams.retries`` times, then raises ``BackendError``.

Angles come from encoder counts through ``CountDecoder``: unwrapped modulo the counter width,
zeroed at the first sample after open (and after a firmware restart) at ``pitch_zero`` /
``yaw_zero``. The beam must be at rest there, which ``RestCheck`` verifies: after each zeroing
the motors stay at 0 V until both angles have stayed within ``rest_tolerance`` of the zero for
``rest_time``; a larger move takes the zero again at that sample and starts the wait anew
(a zero taken mid-swing would offset every angle the controllers see). Rates are estimated
as in the simulation (``sensing.RateEstimator``) from the device's sample times when it has
a clock. A sample is ``stale`` when it took longer than ``stale_latency`` or the device gave
no new sample, and ``implausible`` when the device flags an encoder fault or an angle is not
finite. Jumps faster than the rig can move are the driver's check (``safety.FaultDetector``),
not repeated here.
"""

from dataclasses import dataclass
from dataclasses import replace
import math
import time
from typing import Dict
from typing import Optional
from typing import Tuple

from trms_afc.base.fields import check
from trms_afc.base.fields import choice
from trms_afc.base.fields import ranged
from trms_afc.rig.contract import BackendError
from trms_afc.rig.contract import Capabilities
from trms_afc.rig.contract import empty_status
from trms_afc.rig.contract import Reading
from trms_afc.physics.plant import saturate
from trms_afc.physics.plant import U_LIMIT
from trms_afc.physics.sensing import RateEstimator
from trms_afc.physics.sensing import SensingParams

TWO_PI = 2.0 * math.pi


class TransientError(Exception):
    """One I/O attempt failed in a way a retry may cure (timeout, CRC error, busy card)."""


@dataclass(frozen=True)
class HardwareParams:
    """Rig settings shared by every real backend (``hardware.*`` driver parameters)."""

    retries: int = ranged(3, 0, 20,
                          'real rigs: attempts after a failed I/O attempt (timeout, CRC error) '
                          'before the backend raises BackendError (driver FAULT)')
    stale_latency: float = ranged(0.005, 0.0001, 1.0,
                                  'real rigs: a sample slower than this to arrive is flagged '
                                  'stale [s]')
    pitch_sign: int = choice(1, (1, -1), 'real rigs: -1 if the pitch encoder counts the other way')
    yaw_sign: int = choice(1, (1, -1), 'real rigs: -1 if the yaw encoder counts the other way')
    pitch_zero: float = ranged(0.0, -3.141592653589793, 3.141592653589793,
                               'real rigs: pitch of the pose at open, the beam at rest '
                               '(docs/hardware.md, calibration) [rad]')
    yaw_zero: float = ranged(0.0, -3.141592653589793, 3.141592653589793,
                             'real rigs: yaw of the pose at open [rad]')
    rest_time: float = ranged(0.5, 0.0, 10.0,
                              'real rigs: after zeroing the angles (open, firmware restart) '
                              'the motors stay at 0 V until the beam has been at rest this '
                              'long; 0 trusts the first sample [s]')
    rest_tolerance: float = ranged(0.01, 0.001, 0.04,
                                   'real rigs: a move of either angle further than this from '
                                   'the zero during hardware.rest_time takes the zero again '
                                   'there (below fault.jump_margin + fault.max_rate / '
                                   'rate_hz) [rad]')

    def validate(self) -> None:
        """Raise ValueError naming the bad field."""
        check(self, 'hardware')


@dataclass(frozen=True)
class RawSample:
    """What one ``_sample`` attempt got from the device."""

    counts: Tuple[int, int]          # raw pitch and yaw counters (any width, wrapped)
    stamp: float                     # host monotonic time the sample arrived [s]
    latency: float                   # how long the attempt took [s]
    device_time: Optional[float] = None  # the device's clock [s] (None: use the host's)
    fault: bool = False              # the device flags an encoder fault
    fresh: bool = True               # False: the device repeats its previous sample


class CountDecoder:
    """
    One axis' angle from a wrapping counter: unwrap, scale, orient, offset.

    The first count after ``reset`` is the zero pose (angle ``zero``); later counts are
    unwrapped by the shortest way round ``2**bits`` (the counter must not move half its
    range between two samples).
    """

    def __init__(self, counts_per_rev: int, bits: int, sign: int = 1, zero: float = 0.0):
        if counts_per_rev <= 0 or bits < 2:
            raise ValueError(f'bad encoder: {counts_per_rev} counts/rev, {bits} bits')
        self.resolution = TWO_PI / counts_per_rev
        self.modulus = 1 << bits
        self.sign = sign
        self.zero = zero
        self.reset()

    def reset(self) -> None:
        """Take the next count as the zero pose."""
        self._last = None
        self.count = 0

    def angle(self, raw: int) -> float:
        """Feed one raw counter value; return the angle [rad]."""
        raw %= self.modulus
        if self._last is not None:
            delta = (raw - self._last) % self.modulus
            if delta >= self.modulus // 2:
                delta -= self.modulus
            self.count += delta
        self._last = raw
        return self.zero + self.sign * self.count * self.resolution


class RestCheck:
    """
    Whether the beam has stayed at the zero pose long enough to trust the zero.

    ``start(t)`` at a zeroing; then ``moved(offsets, t)`` per sample, with both angles'
    distance from the zero [rad] at device time ``t`` [s], tells whether to take the zero
    again here (the wait starts anew). ``at_rest`` turns True after ``rest_time`` without a
    move, and stays so until the next ``start``.
    """

    def __init__(self, rest_time: float, tolerance: float):
        self.rest_time = rest_time
        self.tolerance = tolerance
        self.restarts = 0
        self.start(None)

    def start(self, t: Optional[float]) -> None:
        """Wait anew: a zero was taken at ``t`` (None: at the next sample)."""
        self.since = t
        self.at_rest = self.rest_time <= 0.0

    def moved(self, offsets: Tuple[float, float], t: float) -> bool:
        """Judge one sample; return whether the zero must be taken again here."""
        if self.at_rest:
            return False
        if self.since is None:
            self.since = t
        if not max(abs(a) for a in offsets) <= self.tolerance:
            self.restarts += 1
            self.since = t
            return True
        self.at_rest = t - self.since >= self.rest_time
        return False


class HardwareBackend:
    """The contract of ``backends`` over a real rig's I/O hooks (see the module docstring)."""

    name = 'hardware'

    def __init__(self, hardware: HardwareParams = None, u_limit: float = U_LIMIT,
                 sensing_params: SensingParams = None):
        self.hardware = hardware or HardwareParams()
        self.hardware.validate()
        if not (math.isfinite(u_limit) and u_limit > 0.0):
            raise ValueError(f'u_limit must be finite and > 0, got {u_limit}')
        self.u_limit = float(u_limit)
        self._cutoff = (sensing_params or SensingParams()).velocity_cutoff_hz
        self.is_open = False
        self.armed = False
        self.disarmed_because = 'not open'
        self.u = (0.0, 0.0)          # held command [V]
        self.counters = self._fresh_counters()
        self.wind_enabled = False
        self._opened_at = time.monotonic()
        self._decoders = None
        self._rates = None
        self._last = None            # (RawSample, Reading) of the previous sample
        self._seq = 0
        self.rest = RestCheck(self.hardware.rest_time, self.hardware.rest_tolerance)

    def _fresh_counters(self) -> Dict[str, object]:
        return empty_status()

    # -- hooks --------------------------------------------------------------------------

    def _connect(self) -> None:
        """Check the device and put both outputs at 0 V; raise BackendError with the cause."""
        raise NotImplementedError

    def _disconnect(self) -> None:
        """Put 0 V out and release the device; never raise."""
        raise NotImplementedError

    def _sample(self) -> RawSample:
        """Read the counters once; TransientError if a retry may help."""
        raise NotImplementedError

    def _apply(self, u_main: float, u_tail: float) -> None:
        """Put voltages out once (or leave them to the next sample); TransientError."""
        raise NotImplementedError

    def _stop_outputs(self) -> None:
        """Put 0 V out now (``safe_stop``); by default through ``_apply``."""
        self._apply(0.0, 0.0)

    def _prepare_arm(self) -> None:
        """Make sure the device can be driven before ``arm``; BackendError if not."""

    def capabilities(self) -> Capabilities:
        """Describe the rig."""
        raise NotImplementedError

    # -- the contract -------------------------------------------------------------------

    @property
    def output(self) -> Tuple[float, float]:
        """
        Return what the device is told to apply: the held command if armed, else 0 V.

        Also 0 V until the beam has been at rest since the last zeroing (``RestCheck``).
        """
        return self.u if self.armed and self.at_rest else (0.0, 0.0)

    @property
    def at_rest(self) -> bool:
        """Tell whether the beam has been at rest since the last zeroing (``RestCheck``)."""
        return self.rest.at_rest

    @property
    def time(self) -> float:
        """Return seconds since the backend was opened (monotonic)."""
        return time.monotonic() - self._opened_at

    def open(self) -> None:
        """Connect (BackendError says what is missing), outputs at 0 V, armed."""
        if self.is_open:
            return
        self.u = (0.0, 0.0)
        self.armed = False
        self._prime()
        self._connect()
        self._opened_at = time.monotonic()
        self.is_open = True
        self.armed = True
        self.disarmed_because = ''

    def _prime(self) -> None:
        """
        Load the kernels a write and a read reach, before the device is connected.

        Their first call loads numba's machine code (compiles it, on the first run after a
        change: seconds): not in the driver's first ticks (``SimBackend.prime``).
        """
        saturate(0.0, self.u_limit)
        rate = RateEstimator(self._cutoff)
        for dt in (0.0, 1e-3):
            rate.update(0.0, dt)

    def close(self) -> None:
        """0 V on both motors, then release the device; idempotent."""
        if not self.is_open:
            return
        self.safe_stop()
        self._disconnect()
        self.is_open = False
        self.armed = False
        self.disarmed_because = 'closed'

    def arm(self) -> None:
        """Let writes drive the motors again (after a reconnect), from 0 V."""
        if not self.is_open:
            raise BackendError(f'{self.name} backend is not open')
        self._prepare_arm()
        self.u = (0.0, 0.0)
        self.armed = True
        self.disarmed_because = ''

    def disarm(self, reason: str) -> None:
        """Hold 0 V until ``arm()``; the hooks call it on a reconnect or a lost session."""
        self.armed = False
        self.u = (0.0, 0.0)
        self.disarmed_because = reason

    def safe_stop(self) -> None:
        """0 V on both motors now, up to 1 + retries attempts; never raises (errors counted)."""
        self.u = (0.0, 0.0)
        if not self.is_open:
            return
        for _ in range(self.hardware.retries + 1):
            try:
                self._stop_outputs()
                return
            except BackendError:  # the link is gone: the device's own safety takes over
                self.counters['io_errors'] += 1
                return
            except Exception:  # safe_stop must never raise
                self.counters['io_errors'] += 1

    def write(self, u_main: float, u_tail: float) -> Tuple[float, float]:
        """Hold ``(u_main, u_tail)`` [V] clamped (NaN -> 0); return what the device gets."""
        if not self.is_open:
            return (0.0, 0.0)
        lim = self.u_limit
        self.u = (saturate(u_main, lim), saturate(u_tail, lim))
        out = self.output
        self._retrying('write', lambda: self._apply(*out))
        return out

    def read(self) -> Reading:
        """Sample the encoders (bounded retries, then BackendError) into a ``Reading``."""
        if not self.is_open:
            raise BackendError(f'{self.name} backend is not open')
        sample = self._retrying('read', self._sample)
        return self._reading(sample)

    def advance(self, elapsed: float) -> int:
        """Let time pass: a real rig moves by itself; no plant steps."""
        return 0

    def status(self) -> Dict[str, object]:
        """Return the counters (``backends.STATUS_KEYS`` and this backend's extras)."""
        return dict(self.counters, armed=self.armed, disarmed_because=self.disarmed_because,
                    at_rest=self.at_rest, rest_restarts=self.rest.restarts)

    def set_sensing(self, params: SensingParams) -> None:
        """Use the new rate filter cutoff (the other sensing fields model a simulated rig)."""
        self._cutoff = params.velocity_cutoff_hz
        self._rates = None

    # -- shared machinery ---------------------------------------------------------------

    def _set_encoders(self, counts_per_rev: Tuple[int, int], bits: int) -> None:
        """Set up the angle decoding (at connect; again after a firmware restart)."""
        h = self.hardware
        self._decoders = (CountDecoder(counts_per_rev[0], bits, h.pitch_sign, h.pitch_zero),
                          CountDecoder(counts_per_rev[1], bits, h.yaw_sign, h.yaw_zero))
        self._rates = None
        self._last = None
        self.rest.start(None)

    def _retrying(self, what: str, attempt):
        """Run ``attempt`` up to 1 + retries times while it raises TransientError."""
        tries = self.hardware.retries + 1
        for i in range(tries):
            if i:
                self.counters['retries'] += 1
            try:
                return attempt()
            except TransientError as err:
                self.counters['io_errors'] += 1
                last = err
        raise BackendError(f'{self.name}: {what} failed {tries} times in a row; last: {last}')

    def _reading(self, s: RawSample) -> Reading:
        c = self.counters
        c['reads'] += 1
        c['last_latency_s'] = s.latency
        c['max_latency_s'] = max(c['max_latency_s'], s.latency)
        if self._rates is None:
            self._rates = (RateEstimator(self._cutoff), RateEstimator(self._cutoff))
        angles = self._angles(s)
        dt = 0.0
        implausible = s.fault or not all(math.isfinite(a) for a in angles)
        if self._last is not None:
            last_sample = self._last[0]
            t0 = last_sample.device_time if s.device_time is not None else last_sample.stamp
            t1 = s.device_time if s.device_time is not None else s.stamp
            dt = max(0.0, t1 - t0)
        if self._last is not None and not s.fresh:
            c['stale_readings'] += 1
            return replace(self._last[1], stale=True)
        stale = s.latency > self.hardware.stale_latency or (self._last is not None and dt <= 0.0)
        if not implausible and self._moved_from_zero(angles, s):
            angles = self._angles(s)
            for estimator in self._rates:   # no rate from the jump back to the zero
                estimator.reset()
        rates = (self._rates[0].update(angles[0], dt), self._rates[1].update(angles[1], dt))
        self._seq += 1
        c['stale_readings'] += stale
        c['implausible_readings'] += implausible
        reading = Reading(angles[0], rates[0], angles[1], rates[1], stamp=s.stamp,
                          seq=self._seq, stale=stale, implausible=implausible)
        self._last = (s, reading)
        return reading

    def _angles(self, s: RawSample) -> Tuple[float, float]:
        return (self._decoders[0].angle(s.counts[0]), self._decoders[1].angle(s.counts[1]))

    def _moved_from_zero(self, angles: Tuple[float, float], s: RawSample) -> bool:
        """Feed the rest check; on a move take this sample as the zero, return True."""
        if self.rest.at_rest:   # the one check a read pays once the beam was at rest
            return False
        h = self.hardware
        offsets = (angles[0] - h.pitch_zero, angles[1] - h.yaw_zero)
        t = s.device_time if s.device_time is not None else s.stamp
        if not self.rest.moved(offsets, t):
            return False
        for decoder in self._decoders:
            decoder.reset()
        return True
