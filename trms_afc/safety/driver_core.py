"""
The driver's logic without ROS: state machine, command handling, the tick, diagnostics.

Pure (no rclpy); ``nodes.trms_driver`` converts messages and calls it. Every public method
takes the driver's lock, so the rig loop thread and the executor thread can call in at once.

What is written (``_apply``, once per tick, after the reading): 0 V unless the state
is ACTIVE and the last valid command is younger than ``command_timeout`` (the watchdog: one
warning when it trips, applied again when commands return); otherwise the command clamped to
+/-``u_limit``, with outward pushes past the soft stops cut, then at most ``slew_rate`` V/s of
change. Stops are immediate, never slew-limited. A malformed command (not 2 values, NaN/inf)
is dropped and counted; a well-formed one while in ESTOP or FAULT is rejected and counted.

A command only becomes the target (the newest wins; each is counted): it reaches the rig at
the next tick, as in ros2_control's read-update-write cycle. So the voltages a tick writes
are on the motors until the next tick, exactly what ``joint_states`` reports as effort (an
identification needs that timeline), a flood of commands costs the loop no rig I/O, and the
ROS loop has the one period of delay the closed-loop simulation models (``command_delay``).

States (``rules.SafetyStateMachine``): ACTIVE; ESTOP, latched by ``estop`` (a service or a
button message); FAULT, latched by implausible sensor data, a ``BackendError`` or any
exception in a callback (``fail``). Both hold 0 V until ``reset``, which refuses with the
reason while the cause persists. After a reset the motors stay at 0 V until a fresh command
arrives, then ramp at ``slew_rate``.

``halt(reason)`` is the first step of every way out: 0 V, and nothing but 0 V after it.

A real rig also holds 0 V by itself after its angles are zeroed, until the beam has been at
rest (``RigBackend.at_rest``): each change of that is logged and published at once on
``diagnostics`` (``rig_at_rest``), where the controller freezes its adaptation meanwhile.
"""

from dataclasses import dataclass
import threading
import time
from typing import Callable
from typing import Dict
from typing import Optional
from typing import Sequence
from typing import Tuple

from trms_afc.rig.contract import BackendError
from trms_afc.rig.contract import DisturbanceInjection
from trms_afc.rig.contract import Reading
from trms_afc.rig.contract import RigBackend
from trms_afc.safety import rules
from trms_afc.safety.rules import DriverState
from trms_afc.safety.rules import WatchdogStatus

LATE_FACTOR = 1.5          # a tick later than this many periods counts as late
# halt() waits this long for a running tick or command to finish its backend I/O (bounded by
# the backend's retries: 40 ms for the serial defaults) so that 0 V is never written in the
# middle of an exchange; only a hung backend makes it write 0 V beside the callback.
HALT_LOCK_TIMEOUT = 1.0    # [s]
# superseded_commands: valid commands replaced by a newer one before a tick applied them.
COUNTERS = ('ticks', 'late_ticks', 'commands', 'superseded_commands', 'dropped_commands',
            'rejected_commands', 'stale_commands',
            'clamped_commands', 'soft_limit_cuts', 'slew_limited', 'watchdog_trips',
            'watchdog_trips_self_stalled', 'watchdog_recoveries', 'stale_readings', 'faults',
            'estops', 'ignored_estop_releases', 'callback_errors')

# log(level, text, key): level is 'info', 'warn' or 'error'; messages with the same key (not
# None) may be rate-limited by the caller, e.g. one flood of dropped commands.
Log = Callable[[str, str, Optional[str]], None]


@dataclass(frozen=True)
class DriverSettings:
    """What the driver core is configured with (``schema.driver_parameters.driver_settings``)."""

    period: float                    # [s] of the rig loop
    u_limit: float                   # [V]
    command_timeout: float           # [s] watchdog
    slew_rate: float                 # [V/s]
    soft_limits: rules.SoftLimits
    fault_limits: rules.FaultLimits


class DriverCore:
    """The rig behind its safety rules: ``tick``, ``command``, ``estop``, ``reset``, ``halt``."""

    def __init__(self, backend: RigBackend, settings: DriverSettings, log: Log,
                 on_state_change: Callable[[], None] = lambda: None):
        self.backend = backend
        # The backend as a DisturbanceInjection (a simulated rig), else None; checked once,
        # not on every call of the disturbance timer (a runtime Protocol check is slow).
        self.disturbances: Optional[DisturbanceInjection] = (
            backend if isinstance(backend, DisturbanceInjection) else None)
        self.log = log
        self.on_state_change = on_state_change
        self.lock = threading.RLock()
        self.halted = False
        self.counters = dict.fromkeys(COUNTERS, 0)
        now = time.monotonic()
        self.safety = rules.SafetyStateMachine()
        self.watchdog = rules.Watchdog(settings.command_timeout)
        self.shaper = rules.OutputShaper(settings.u_limit, settings.slew_rate,
                                         settings.soft_limits)
        self.faults = rules.FaultDetector(settings.fault_limits)
        self.estop_button = rules.EstopButton()
        self.loop = rules.LoopStats(settings.period, LATE_FACTOR, now)
        self.target = None          # (u_main, u_tail) [V] of the last valid command
        self._fresh_command = False  # a command came since the last tick
        self.applied = (0.0, 0.0)   # [V] what the backend was last told
        self.sample = None          # rules.SensorSample of the last reading
        self._last_write = now
        self._max_command_age = 0.0
        self._tick_gap = 0.0        # [s] between the last two ticks of the rig loop
        self._worst_trip_age = 0.0  # [s] command age at the worst trip not of our own stall
        self.rig_at_rest = None     # backend.at_rest at the last tick (None: no tick yet)

    # -- the way out -------------------------------------------------------------------

    def halt(self, reason: str) -> bool:
        """
        0 V on the rig now and for good; never raises. Return whether the lock was had.

        Marks the core halted first (ticks and commands then do nothing), then writes 0 V
        under the lock, so no tick or command can write after it.
        """
        self.halted = True
        locked = self.lock.acquire(timeout=HALT_LOCK_TIMEOUT)
        try:
            self.backend.safe_stop()
            self.applied = (0.0, 0.0)
            self.target = None
        finally:
            if locked:
                self.lock.release()
        return locked

    def stop_motors(self) -> None:
        """0 V now without a state change (the process is shutting down)."""
        with self.lock:
            self.backend.safe_stop()
            self.applied = (0.0, 0.0)

    def fail(self, where: str, err: BaseException) -> str:
        """Any exception in a callback: 0 V and latched FAULT; return the reason."""
        with self.lock:
            self.backend.safe_stop()
            self.applied = (0.0, 0.0)
            self.counters['callback_errors'] += 1
            kind = 'backend error' if isinstance(err, BackendError) else 'exception'
            reason = f'{kind} in {where}: {type(err).__name__}: {err}'
            self._enter_fault(reason)
            return f'{kind}: {err}'

    # -- stops -------------------------------------------------------------------------

    def _stop(self) -> None:
        """Write 0 V now (the backend's never-raising stop), forget the command, ramp from 0."""
        self.backend.safe_stop()
        self.applied = (0.0, 0.0)
        self.target = None
        self.shaper.stop()

    def _enter_fault(self, reason: str) -> None:
        self._stop()
        self.watchdog.disarm()
        if self.safety.fault(reason):
            self.counters['faults'] += 1
            self.log('error', f'FAULT (latched, 0 V until ~/reset): {reason}', None)
            self.on_state_change()

    def _engage_estop(self, source: str) -> bool:
        self._stop()
        self.watchdog.disarm()
        engaged = self.safety.estop(source)
        if engaged:
            self.counters['estops'] += 1
            self.log('warn', f'E-STOP by {source} (latched, 0 V until ~/reset)', None)
            self.on_state_change()
        return engaged

    # -- the one writer ----------------------------------------------------------------

    def _apply(self, now: float, new_command: bool = False) -> None:
        """Write what may be applied now (see the module docstring)."""
        # A tick stamps ``now`` before it waits for the lock, so another tick (the rig loop's
        # and one called in, as tests do) can have written later: writes keep their order
        # in time (dt >= 0 for the slew).
        now = max(now, self._last_write)
        dt = now - self._last_write
        self._last_write = now
        if self.halted:
            return
        if not self.safety.active:
            self._stop()
            return
        status = self.watchdog.check(now)
        if status is WatchdogStatus.TRIPPED:
            self._count_trip(self.watchdog.age(now))
        elif status is WatchdogStatus.RECOVERED:
            self.counters['watchdog_recoveries'] += 1
            self.log('info', 'voltage_command back: applying commands again', None)
        if self.target is None or not self.watchdog.usable(status):
            if self.applied != (0.0, 0.0) or self.target is not None:
                self._stop()
            return
        self._max_command_age = max(self._max_command_age, self.watchdog.age(now))
        angles = (self.sample.pitch, self.sample.yaw) if self.sample else (0.0, 0.0)
        limited = self.shaper.slew.limited
        volts, clamped, cut = self.shaper.shape(self.target, angles, dt)
        self.counters['slew_limited'] += self.shaper.slew.limited - limited
        self.counters['soft_limit_cuts'] += cut
        self.counters['clamped_commands'] += clamped and new_command
        written = self.backend.write(*volts)
        self.applied = tuple(written) if written is not None else volts

    def _count_trip(self, age: float) -> None:
        """Count a watchdog trip (0 V is written next), telling own stalls from real faults."""
        self.counters['watchdog_trips'] += 1
        if rules.stalled_by_itself(self._tick_gap, age):
            self.counters['watchdog_trips_self_stalled'] += 1
            cause = f'the driver itself did not run for {self._tick_gap * 1e3:.0f} ms'
        else:
            self._worst_trip_age = max(self._worst_trip_age, age)
            cause = 'the commands stopped'
        self.log('warn', f'no valid voltage_command for {age * 1e3:.0f} ms (timeout '
                         f'{self.watchdog.timeout:g} s, {cause}): 0 V on both motors', None)

    # -- inputs ------------------------------------------------------------------------

    def begin(self, now: float = None) -> None:
        """
        Tell the core its loop starts at ``now``: the first tick interval counts from here.

        The time since the core was built (the backend's ``open``, seconds on a first run
        after a change) is no late tick, and no wall time for the simulation to catch up.
        A real rig that waits for its beam at rest is announced here, before the loop.
        """
        with self.lock:
            self.loop.restart(time.monotonic() if now is None else now)
            self._follow_rest()

    def tick(self, now: float = None) -> Optional[Reading]:
        """
        One rig-loop step: advance, read, check, write; return the reading to publish.

        None when halted or when the backend flags the sample stale (counted).
        """
        with self.lock:
            if self.halted:
                return None
            now = time.monotonic() if now is None else now
            elapsed = self._tick_gap = self.loop.tick(now)
            self.counters['ticks'] = self.loop.ticks
            self.counters['late_ticks'] = self.loop.late_ticks
            self.backend.advance(elapsed)
            reading = self.backend.read()
            self._follow_rest()
            self.sample = rules.SensorSample.of(reading)
            if self.safety.state is not DriverState.FAULT:
                reason = self.faults.check(self.sample, self.applied, now)
                if reason:
                    self._enter_fault(reason)
            self._apply(now, new_command=self._fresh_command)
            self._fresh_command = False
            if self.sample.stale:
                self.counters['stale_readings'] += 1
                return None
            return reading

    def _follow_rest(self) -> None:
        """Announce each change of whether a real rig holds 0 V until its beam has rested."""
        if self.backend.at_rest is self.rig_at_rest:
            return
        was, self.rig_at_rest = self.rig_at_rest, self.backend.at_rest
        if self.rig_at_rest and was is None:
            return   # at rest from the start (a simulated rig): nothing to announce
        if self.rig_at_rest:
            # The backend held 0 V whatever was written: ramp from there, not from the target.
            self.shaper.stop()
            self.log('info', 'the beam is at rest at its zero: the motors follow commands', None)
        else:
            self.log('warn', 'angles zeroed: 0 V on both motors until the beam has been at rest '
                             'for hardware.rest_time', None)
        self.on_state_change()

    def command(self, volts: Optional[Tuple[float, float]], reason: str = '',
                arrival: Optional[float] = None) -> bool:
        """
        Take a ``voltage_command`` parsed by ``schema.interfaces.parse_voltage_command``.

        ``volts`` None (with its ``reason``) is a malformed message: dropped and counted.
        ``arrival`` [s, ``time.monotonic``] is when the message came (default: now); the
        watchdog's deadline runs from it. One older than ``command_timeout`` (queued while
        the loop stalled) is dropped and counted as stale: it cannot move the motors or
        extend the deadline. Return whether the command is now the target.
        """
        now = time.monotonic()
        came = now if arrival is None else min(float(arrival), now)
        with self.lock:
            if volts is None:
                self.counters['dropped_commands'] += 1
                self.log('warn', f'dropped voltage_command ({reason}); '
                                 f'{self.counters["dropped_commands"]} so far',
                         'dropped_commands')
                return False
            if not self.safety.active:
                self.counters['rejected_commands'] += 1
                self.log('warn', f'{self.safety.state.value}: voltage_command rejected (0 V '
                                 f'until ~/reset); {self.counters["rejected_commands"]} so far',
                         'rejected_commands')
                return False
            if self.halted:
                return False
            if now - came > self.watchdog.timeout:
                self.counters['stale_commands'] += 1
                self.log('warn', f'dropped a voltage_command {now - came:.3f} s old (over '
                                 f'command_timeout {self.watchdog.timeout:g} s); '
                                 f'{self.counters["stale_commands"]} so far', 'stale_commands')
                return False
            self.target = volts
            self.watchdog.feed(came)
            self.counters['commands'] += 1
            self.counters['superseded_commands'] += self._fresh_command
            self._fresh_command = True
            return True

    def estop_message(self, pressed: bool) -> None:
        """Take a button bridge's ``estop`` message: true engages, false never releases."""
        with self.lock:
            if self.estop_button.message(pressed, time.monotonic()):
                self._engage_estop('estop topic')
            else:
                self.counters['ignored_estop_releases'] = self.estop_button.ignored_releases

    def estop(self, engage: bool) -> Tuple[bool, str]:
        """Answer ``~/estop``: true engages and latches; false is refused."""
        with self.lock:
            if engage:
                engaged = self._engage_estop('~/estop service')
                return True, ('E-STOP engaged: 0 V until ~/reset' if engaged else
                              f'already {self.safety.state.value}')
            return False, (f'{self.safety.state.value}: ~/estop false does not release; '
                           'only ~/reset does')

    def _reset_blocker(self, now: float) -> Optional[str]:
        """Return why a reset must be refused now, or None."""
        if self.estop_button.held(now):
            return 'the e-stop button is still pressed (estop topic true)'
        try:
            self.sample = rules.SensorSample.of(self.backend.read())
        except BackendError as err:
            return f'backend still failing: {err}'
        return self.faults.persisting(self.sample)

    def reset(self) -> Tuple[bool, str]:
        """Answer ``~/reset``: release ESTOP / FAULT unless the cause persists."""
        with self.lock:
            now = time.monotonic()
            was = self.safety.state
            ok, message = self.safety.reset(
                None if was is DriverState.ACTIVE else self._reset_blocker(now))
            if ok and was is not DriverState.ACTIVE:
                try:
                    # A real rig is disarmed after a reconnect or a firmware watchdog trip:
                    # only an explicit reset re-arms it (docs/hardware.md).
                    self.backend.arm()
                except BackendError as err:
                    message = f'reset refused: backend cannot be armed: {err}'
                    self.log('warn', message, None)
                    return False, message
                self.faults.restart(now)
                self.watchdog.disarm()
                self._stop()
                self.log('info', message, None)
                self.on_state_change()
            elif not ok:
                self.log('warn', message, None)
            return ok, message

    # -- disturbances (a simulated rig only) -------------------------------------------

    def _disturbance_refusal(self) -> Optional[str]:
        if self.disturbances is None:
            return f'backend {self.backend.name} cannot inject disturbances'
        if not self.backend.is_open:
            return 'backend is closed'
        return None

    def enable_wind(self, on: bool, describe: Callable[[bool], str]) -> Tuple[bool, str]:
        """Switch the fan; ``describe(on)`` words the answer of a change."""
        with self.lock:
            refusal = self._disturbance_refusal()
            if refusal:
                return False, refusal
            was = self.disturbances.wind_enabled
            self.disturbances.set_wind_enabled(on)
            state = 'on' if on else 'off'
            return True, f'wind already {state}' if was == on else describe(on)

    def inject(self, what: str, make: Callable[[float], object]) -> Tuple[bool, object]:
        """
        Schedule a ``gust`` or ``jerk`` built by ``make(sim_time)``; return (ok, it or why).

        A gust needs the wind on.
        """
        with self.lock:
            refusal = self._disturbance_refusal()
            if refusal:
                return False, refusal
            rig = self.disturbances
            if what == 'gust' and not rig.wind_enabled:
                return False, 'the wind is off: call ~/enable_wind first'
            event = make(rig.time)
            try:
                (rig.add_gust if what == 'gust' else rig.add_jerk)(event)
            except ValueError as err:     # too many pending: refused, nothing changes
                return False, str(err)
            return True, event

    # -- live settings -----------------------------------------------------------------

    def configure(self, command_timeout: float = None, slew_rate: float = None,
                  soft_limits: rules.SoftLimits = None, fault_limits: rules.FaultLimits = None,
                  sensing=None, wind=None, max_catch_up: float = None) -> None:
        """Change the settings live (None: unchanged); wind and pacing reach a sim only."""
        with self.lock:
            if sensing is not None:
                self.backend.set_sensing(sensing)
            rig = self.disturbances
            if rig is not None and wind is not None:
                rig.set_wind_params(wind)
            if rig is not None and max_catch_up is not None:
                rig.set_max_catch_up(max_catch_up)
            if command_timeout is not None:
                self.watchdog.timeout = command_timeout
            if slew_rate is not None:
                self.shaper.slew.rate = slew_rate
            if soft_limits is not None:
                self.shaper.limits = soft_limits
            if fault_limits is not None:
                self.faults.limits = fault_limits

    # -- diagnostics -------------------------------------------------------------------

    def state_message(self) -> Tuple[DriverState, str]:
        """Return the state and its one-line description."""
        s = self.safety
        message = {DriverState.ACTIVE: 'ok', DriverState.ESTOP: s.estop_source,
                   DriverState.FAULT: s.fault_reason}[s.state]
        return s.state, f'{s.state.value}: {message}'

    def diagnostics_values(self, now: float, skipped_ticks: int = 0,
                           loop_scheduling: str = '') -> Dict[str, object]:
        """Return the key/values of one diagnostics status, restarting the window figures."""
        with self.lock:
            rate, longest = self.loop.window(now)
            s = self.safety
            values = {'state': s.state.value, 'fault_reason': s.fault_reason,
                      'estop_source': s.estop_source, 'loop_rate_hz': f'{rate:.1f}',
                      'max_tick_interval_ms': f'{longest * 1e3:.2f}',
                      'max_command_age_ms': f'{self._max_command_age * 1e3:.2f}',
                      'worst_trip_command_age_ms': f'{self._worst_trip_age * 1e3:.2f}',
                      'u_main': f'{self.applied[0]:.4f}', 'u_tail': f'{self.applied[1]:.4f}',
                      'u_limit': f'{self.shaper.u_limit:g}',
                      'rig_at_rest': bool(self.backend.at_rest)}
            self._max_command_age = 0.0
            values.update(self.counters)
            values['skipped_ticks'] = skipped_ticks
            values['loop_scheduling'] = loop_scheduling
            status = dict(self.backend.status())
            rig = self.disturbances
            if rig is not None:
                values.update(plant_steps=status['plant_steps'], stalls=status['stalls'],
                              dropped_time=f'{status["dropped_time"]:.3f}',
                              sim_time=f'{rig.time:.3f}', wind_enabled=rig.wind_enabled)
            values.update({f'backend.{k}': v for k, v in status.items()})
            return values

    def disturbance_values(self) -> Optional[Tuple[float, Sequence[float]]]:
        """Return (wind speed [m/s], disturbance torques [N m]) of a simulated rig, or None."""
        rig = self.disturbances
        if rig is None:
            return None
        with self.lock:
            return float(rig.wind_speed), tuple(rig.disturbance)
