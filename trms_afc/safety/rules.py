"""
The safety core of the nodes: watchdogs, output shaping, faults, the driver's state machine.

Pure (no rclpy), so every rule is unit-tested without ROS (``test/test_safety.py``); the
nodes only convert messages and call these classes. Times are seconds of one monotonic
clock (``time.monotonic()``), voltages volts, angles rad.

* ``Watchdog``: is the last valid input younger than a timeout? One ``check(now)`` per tick
  says FRESH / TRIPPED (this call: warn once) / EXPIRED / RECOVERED (this call: data is
  back) / IDLE (nothing yet). The driver's command watchdog and the controller's joint-state
  timeout are both one.
* ``StampOrder``: drops a stamped sample older than the last accepted one (reordered).
* ``SlewLimiter``: at most ``rate`` V/s of change per channel; a stop bypasses it.
* ``SoftLimits``: past a soft stop no voltage that pushes further out is applied. Sign
  conventions of ``plant``: u_main > 0 raises the pitch, u_tail > 0 turns the yaw positive.
* ``OutputShaper``: clamp, slew, soft stops: what a command becomes on the motors.
* ``FaultDetector``: implausible sensor data (non-finite values, a jump no rig can make, an
  encoder frozen while its motor drives, backend-flagged samples, stale samples).
* ``EstopButton``: the hardware button bridge's input; a held button blocks ``reset``.
* ``SafetyStateMachine``: ACTIVE / ESTOP / FAULT, both latched; only ``reset`` releases,
  and it refuses while the cause persists.
* ``LoopStats``: tick rate, late ticks and the longest interval, per diagnostics window.
* ``guard``: wraps a callback so an exception calls a handler instead of escaping.
"""

from dataclasses import dataclass
import enum
import functools
import math
from typing import Callable
from typing import Optional
from typing import Sequence
from typing import Tuple

from trms_afc.base import fields
from trms_afc.base.fields import ranged
from trms_afc.physics.plant import saturate

ESTOP_HOLD = 0.5    # [s] a button bridge that sent ``true`` this recently is still held


def clamp(value: float, low: float, high: float) -> float:
    """Clamp ``value`` to [low, high]; NaN maps to the nearer-to-zero end (0 if inside)."""
    if value != value:
        return min(max(0.0, low), high)
    return low if value < low else (high if value > high else value)


def finite(values: Sequence[float]) -> bool:
    """Tell whether every value is a finite number."""
    try:
        return all(math.isfinite(v) for v in values)
    except TypeError:
        return False


class WatchdogStatus(str, enum.Enum):
    """What one ``Watchdog.check`` found."""

    IDLE = 'idle'            # nothing fed yet
    FRESH = 'fresh'          # the last feed is younger than the timeout
    RECOVERED = 'recovered'  # fresh again after an expiry (reported once)
    TRIPPED = 'tripped'      # expired at this check (reported once: warn here)
    EXPIRED = 'expired'      # still expired


class Watchdog:
    """Tell whether inputs are fresh: ``feed(now)`` on each valid input, ``check(now)``."""

    def __init__(self, timeout: float):
        self.timeout = float(timeout)
        self.last_feed: Optional[float] = None
        self.trips = 0
        self._expired = False
        self._recovering = False

    def feed(self, now: float) -> None:
        """Record a valid input at ``now``."""
        if self._expired:
            self._recovering = True
        self._expired = False
        self.last_feed = now

    def disarm(self) -> None:
        """Forget the last input (IDLE): a new one is needed before anything is FRESH."""
        self.last_feed = None
        self._expired = False
        self._recovering = False

    def age(self, now: float) -> float:
        """Return the seconds since the last feed (inf if none)."""
        return math.inf if self.last_feed is None else now - self.last_feed

    def check(self, now: float) -> WatchdogStatus:
        """Return the status at ``now``; TRIPPED and RECOVERED are reported once each."""
        if self.last_feed is None:
            return WatchdogStatus.IDLE
        if now - self.last_feed > self.timeout:
            if self._expired:
                return WatchdogStatus.EXPIRED
            self._expired = True
            self._recovering = False
            self.trips += 1
            return WatchdogStatus.TRIPPED
        if self._recovering:
            self._recovering = False
            return WatchdogStatus.RECOVERED
        return WatchdogStatus.FRESH

    @staticmethod
    def usable(status: WatchdogStatus) -> bool:
        """Tell whether the input may be used under ``status``."""
        return status in (WatchdogStatus.FRESH, WatchdogStatus.RECOVERED)


# A timeout is the node's own doing when its loop was not running for at least this share of
# the silence just before it noticed (the process was descheduled or starved of the GIL).
SELF_STALL_SHARE = 0.5


def stalled_by_itself(own_gap: float, silence: float, share: float = SELF_STALL_SHARE) -> bool:
    """
    Tell whether a timeout after ``silence`` s was caused by the node's own stall.

    ``own_gap`` [s] is how long the node's loop had not run when it noticed the timeout: data
    that came during that gap waited unread, so the silence is the node's own when the gap
    covers ``share`` of it. Otherwise the sender really went quiet (a real fault).
    """
    return silence > 0.0 and own_gap >= share * silence


class StampOrder:
    """Accept stamped samples in order only: an older stamp than the last is reordered."""

    def __init__(self):
        self.last_stamp: Optional[float] = None
        self.reordered = 0

    def accept(self, stamp: float) -> bool:
        """Tell whether a sample stamped ``stamp`` [s] may be used (0 = unstamped: yes)."""
        if stamp <= 0.0:
            return True
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.reordered += 1
            return False
        self.last_stamp = stamp
        return True

    def forget(self) -> None:
        """Accept any next stamp (after an outage: the sender may have restarted)."""
        self.last_stamp = None


class SlewLimiter:
    """Limit the change of each channel to ``rate`` V/s; ``step`` returns what to apply."""

    def __init__(self, rate: float, channels: int = 2):
        if not rate > 0.0:
            raise ValueError(f'slew rate must be > 0 V/s, got {rate}')
        self.rate = float(rate)
        self.value = (0.0,) * channels
        self.limited = 0

    def reset(self, value: Sequence[float] = None) -> None:
        """Jump to ``value`` (default 0 V): a stop is never slew-limited."""
        self.value = tuple(float(v) for v in value) if value is not None else \
            (0.0,) * len(self.value)

    def step(self, target: Sequence[float], dt: float) -> Tuple[float, ...]:
        """Move toward ``target`` by at most ``rate * dt`` per channel; return the new value."""
        dt = dt if dt > 0.0 else 0.0
        most = self.rate * dt
        out = tuple(clamp(t, v - most, v + most) for t, v in zip(target, self.value))
        if out != tuple(target):
            self.limited += 1
        self.value = out
        return out


@dataclass(frozen=True)
class SoftLimits:
    """Soft stops [rad] of both axes; past one, outward voltages are cut to 0 V."""

    pitch: Tuple[float, float]
    yaw: Tuple[float, float]

    def __post_init__(self):
        """Refuse an empty or non-finite range."""
        for axis, (lo, hi) in (('pitch', self.pitch), ('yaw', self.yaw)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f'soft limits of {axis} must be finite with min < max, '
                                 f'got [{lo}, {hi}]')

    def apply(self, u_main: float, u_tail: float, pitch: float,
              yaw: float) -> Tuple[Tuple[float, float], bool]:
        """
        Return ((u_main, u_tail) with outward pushes cut, whether anything was cut).

        u_main > 0 raises the pitch, u_tail > 0 turns the yaw positive (``plant``). An axis
        whose angle is not finite gets 0 V (nothing is known about where it is).
        """
        out = (self._axis(u_main, pitch, self.pitch), self._axis(u_tail, yaw, self.yaw))
        return out, out != (u_main, u_tail)

    @staticmethod
    def _axis(u: float, angle: float, limits: Tuple[float, float]) -> float:
        if not math.isfinite(angle):
            return 0.0
        if angle >= limits[1] and u > 0.0:
            return 0.0
        if angle <= limits[0] and u < 0.0:
            return 0.0
        return u


class OutputShaper:
    """
    What a command becomes on the motors: ``shape(target, angles, dt)``.

    Clamp to +/-``u_limit``, move toward it by at most ``slew_rate * dt``, then cut any
    voltage pushing past a soft stop (at once: a cut is a stop, never slew-limited; the ramp
    restarts from the cut value). ``stop()`` is the immediate 0 V of the watchdog, e-stop
    and faults.
    """

    def __init__(self, u_limit: float, slew_rate: float, limits: SoftLimits):
        self.u_limit = float(u_limit)
        self.slew = SlewLimiter(slew_rate)
        self.limits = limits

    def stop(self) -> None:
        """Restart from 0 V (the caller writes the 0 V)."""
        self.slew.reset()

    def shape(self, target: Tuple[float, float], angles: Tuple[float, float],
              dt: float) -> Tuple[Tuple[float, float], bool, bool]:
        """Return (volts to apply, the target was clamped, a soft stop cut something)."""
        clamped = (saturate(target[0], self.u_limit), saturate(target[1], self.u_limit))
        ramped = self.slew.step(clamped, dt)
        volts, cut = self.limits.apply(ramped[0], ramped[1], angles[0], angles[1])
        if cut:
            self.slew.reset(volts)
        return volts, clamped != tuple(target), cut


@dataclass(frozen=True)
class FaultLimits:
    """What sensor data the rig can produce; beyond it the driver latches FAULT."""

    max_rate: float = ranged(10.0, 0.1, 1000.0,
                             'fastest angle change the rig can make; a bigger jump between two '
                             'samples (plus fault.jump_margin) latches FAULT [rad/s]')
    jump_margin: float = ranged(0.05, 0.0, 1.0,
                                'noise and quantisation allowed on top of max_rate * dt [rad]')
    frozen_time: float = ranged(1.0, 0.0, 60.0,
                                'an angle unchanged this long while its motor drives latches '
                                'FAULT (frozen encoder); 0 disables [s]')
    frozen_min_voltage: float = ranged(0.5, 0.0, 24.0,
                                       '|u| of the axis motor (main: pitch, tail: yaw) that '
                                       'counts as driving for fault.frozen_time [V]')
    stale_time: float = ranged(0.1, 0.0, 10.0,
                               'backend-flagged stale samples for longer than this latch FAULT '
                               '[s]')

    def validate(self) -> None:
        """Raise ValueError naming the first out-of-range limit."""
        fields.check(self, 'fault')


@dataclass(frozen=True)
class SensorSample:
    """The fields of a backend reading the fault detector uses."""

    pitch: float
    yaw: float
    rates: Tuple[float, float] = (0.0, 0.0)
    stale: bool = False
    implausible: bool = False

    @classmethod
    def of(cls, reading) -> 'SensorSample':
        """Take a ``backends.Reading`` (old or new: the flags default to False)."""
        return cls(float(reading.pitch), float(reading.yaw),
                   (float(reading.pitch_rate), float(reading.yaw_rate)),
                   bool(getattr(reading, 'stale', False)),
                   bool(getattr(reading, 'implausible', False)))


class FaultDetector:
    """
    Find implausible sensor data: ``check(sample, volts, now)`` -> reason or None.

    Per axis (pitch driven by the main motor, yaw by the tail): a non-finite value; a change
    larger than ``max_rate * dt + jump_margin`` since the previous sample (dt measured);
    the angle bit-identical for ``frozen_time`` while that motor had ``|u| >=
    frozen_min_voltage`` all along. Also a backend's ``implausible`` flag and ``stale``
    samples for longer than ``stale_time``. It only reports; latching is the state
    machine's.
    """

    AXES = ('pitch', 'yaw')

    def __init__(self, limits: FaultLimits = None):
        self.limits = limits or FaultLimits()
        self.restart()

    def restart(self, now: Optional[float] = None) -> None:
        """Forget the history (after a reset): the next sample is not compared."""
        self._previous: Optional[SensorSample] = None
        self._previous_time = now
        self._unchanged_since = [now, now]
        self._driven_since = [None, None]
        self._stale_since: Optional[float] = None

    def persisting(self, sample: Optional[SensorSample]) -> Optional[str]:
        """Return why data is still bad now (blocks a reset), or None."""
        if sample is None:
            return 'no sensor sample'
        if not finite((sample.pitch, sample.yaw) + tuple(sample.rates)):
            return f'sensor still non-finite: pitch {sample.pitch}, yaw {sample.yaw}'
        if sample.implausible:
            return 'backend still flags the sample implausible'
        return None

    def check(self, sample: SensorSample, volts: Tuple[float, float],
              now: float) -> Optional[str]:
        """Return the reason this sample is implausible, or None."""
        reason = self.persisting(sample)
        if reason:
            return reason.replace('still ', '')
        lim = self.limits
        if sample.stale:
            if self._stale_since is None:
                self._stale_since = now
            if now - self._stale_since > lim.stale_time:
                return f'sensor stale for {now - self._stale_since:.3f} s'
            return None
        self._stale_since = None
        angles = (sample.pitch, sample.yaw)
        previous, self._previous = self._previous, sample
        previous_time, self._previous_time = self._previous_time, now
        if previous is None or previous_time is None:
            self._unchanged_since = [now, now]
            return None
        dt = max(0.0, now - previous_time)
        for i, axis in enumerate(self.AXES):
            step = abs(angles[i] - (previous.pitch, previous.yaw)[i])
            bound = lim.max_rate * dt + lim.jump_margin
            if step > bound:
                return (f'{axis} jumped {step:.3f} rad in {dt * 1e3:.1f} ms '
                        f'(at most {bound:.3f} rad is possible)')
            if step > 0.0:
                self._unchanged_since[i] = now
            driving = abs(volts[i]) >= lim.frozen_min_voltage
            if not driving:
                self._driven_since[i] = None
            elif self._driven_since[i] is None:
                self._driven_since[i] = previous_time
            if lim.frozen_time > 0.0 and driving:
                since = max(self._unchanged_since[i], self._driven_since[i])
                if now - since >= lim.frozen_time:
                    return (f'{axis} encoder frozen at {angles[i]:.4f} rad for '
                            f'{now - since:.2f} s while its motor drives ({volts[i]:+.2f} V)')
        return None


class EstopButton:
    """The ``estop`` topic: ``true`` presses (engages), ``false`` releases the button only."""

    def __init__(self, hold: float = ESTOP_HOLD):
        self.hold = float(hold)
        self._pressed_at: Optional[float] = None
        self.ignored_releases = 0

    def message(self, pressed: bool, now: float) -> bool:
        """Take one message; return True if it asks to engage the e-stop."""
        if pressed:
            self._pressed_at = now
            return True
        self.ignored_releases += 1
        self._pressed_at = None
        return False

    def held(self, now: float) -> bool:
        """Tell whether the button still counts as pressed (a press within ``hold``)."""
        return self._pressed_at is not None and now - self._pressed_at <= self.hold


class DriverState(str, enum.Enum):
    """The driver's safety state (diagnostics show the value)."""

    ACTIVE = 'ACTIVE'   # commands are applied (shaped)
    ESTOP = 'ESTOP'     # latched emergency stop: 0 V until reset
    FAULT = 'FAULT'     # latched fault: 0 V until reset


class SafetyStateMachine:
    """
    ACTIVE / ESTOP / FAULT, both latched; ``reset(blocker)`` is the only way back.

    A fault while in ESTOP is kept too (FAULT wins in ``state``): the reset clears both.
    """

    def __init__(self):
        self.fault_reason = ''
        self.estop_source = ''
        self.faults = 0
        self.estops = 0

    @property
    def state(self) -> DriverState:
        """Return the current state."""
        if self.fault_reason:
            return DriverState.FAULT
        if self.estop_source:
            return DriverState.ESTOP
        return DriverState.ACTIVE

    @property
    def active(self) -> bool:
        """Tell whether commands may be applied."""
        return self.state is DriverState.ACTIVE

    def fault(self, reason: str) -> bool:
        """Latch FAULT with ``reason``; return True if this is a new fault."""
        if self.fault_reason:
            return False
        self.fault_reason = reason or 'fault'
        self.faults += 1
        return True

    def estop(self, source: str) -> bool:
        """Latch the e-stop, engaged by ``source``; return True if newly engaged."""
        if self.estop_source:
            return False
        self.estop_source = source or 'estop'
        self.estops += 1
        return True

    def reset(self, blocker: Optional[str] = None) -> Tuple[bool, str]:
        """Release ESTOP and FAULT unless ``blocker`` (why not) is given; return (ok, text)."""
        if blocker:
            return False, f'reset refused: {blocker}; still {self.state.value}'
        if self.active:
            return True, 'already ACTIVE'
        was = self.state.value
        cause = self.fault_reason or self.estop_source
        self.fault_reason = ''
        self.estop_source = ''
        return True, f'{was} ({cause}) released: ACTIVE, 0 V until a fresh command'


class LoopStats:
    """Tick timing per diagnostics window: ``tick(now)`` each tick, ``window(now)`` at 1 Hz."""

    def __init__(self, period: float, late_factor: float = 1.5, now: float = 0.0):
        self.period = float(period)
        self.late_factor = float(late_factor)
        self.ticks = 0
        self.late_ticks = 0
        self._last = now
        self._window_start = now
        self._window_ticks = 0
        self._window_max = 0.0

    def restart(self, now: float) -> None:
        """Count the next tick interval and window from ``now`` (the loop starts)."""
        self._last = now
        self._window_start = now

    def tick(self, now: float) -> float:
        """Count a tick at ``now``; return the time since the previous one [s]."""
        elapsed = now - self._last
        self._last = now
        self.ticks += 1
        self._window_ticks += 1
        if elapsed > self.late_factor * self.period:
            self.late_ticks += 1
        self._window_max = max(self._window_max, elapsed)
        return elapsed

    def window(self, now: float) -> Tuple[float, float]:
        """Return (rate [Hz], longest tick interval [s]) since the last call, and restart."""
        span = now - self._window_start
        rate = self._window_ticks / span if span > 0.0 else 0.0
        longest = self._window_max
        self._window_start = now
        self._window_ticks = 0
        self._window_max = 0.0
        return rate, longest


def guard(callback: Callable, on_error: Callable[[str, BaseException, tuple], object]):
    """
    Wrap ``callback`` so an Exception calls ``on_error(name, error, args)`` instead.

    The wrapper returns what ``on_error`` returns (a service response, or None).
    KeyboardInterrupt and SystemExit still pass.
    """
    name = getattr(callback, '__name__', 'callback')

    @functools.wraps(callback)
    def guarded(*args):
        try:
            return callback(*args)
        except Exception as err:  # noqa: B902 - every error must reach the handler
            return on_error(name, err, args)
    return guarded
