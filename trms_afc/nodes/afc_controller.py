"""
``afc_controller``: the core's two-axis controller (AFC or PID) as a ROS node.

Inputs: ``joint_states`` (only the angles are used: each controller estimates rates from
them itself, as on the rig) and ``reference`` (sensor_msgs/JointState, names [pitch, yaw]:
position = desired angle [rad], velocity = its rate [rad/s], effort = its acceleration
[rad/s^2]; empty velocity/effort read as 0). A message with wrong names or lengths or a
non-finite value is dropped and counted; a joint state stamped earlier than the last one
used (reordered) or older than ``state_timeout`` on arrival is dropped and counted.

Each step runs ``controller.make_controller(controller, gains)`` with the measured dt since
the last step (at most ``max_dt``) and publishes ``voltage_command`` (data = [u_main, u_tail]
V); ``~/state`` (12 values, ``interfaces.STATE_LAYOUT_DOC``: per axis AFC [s, eps_hat,
|Theta|, u_a, u_r, u_p], PID [e, de, 0, u_i, u_d, u_p]; the layout labels the slots) goes out
at most ``state_rate_hz`` times a second, so a tick has one publish on its hot path. Both
messages are built once and refilled. A non-finite command is never published.

When a step happens is ``tick_mode`` (live):

* ``timer`` (default): a timer at ``rate_hz``, on the steady clock, phase-locked to the
  arrival of joint states (``ros.phase_lock.PhaseLock``, gain ``phase_gain``): each tick comes
  about ``phase_lead`` after a joint state arrived, so it acts on a fresh one, not on one of
  random age (0 to a period) as a free-running timer does. Each tick re-arms the timer for
  the delay the lock asks for (period set to it, ``Timer.reset()``, period set back to the
  nominal one, so a tick that fails leaves a plain timer at ``rate_hz``). Corrections are at
  most a tenth of a period, a late or missing joint state moves nothing, and when joint
  states stop the timer keeps ticking at ``rate_hz`` (the watchdog below is checked there).
* ``arrival``: the joint_states callback itself steps, at the driver's rate; the timer only
  checks the watchdog, every 20 ms (at most half of ``state_timeout``).

``diagnostics`` (1 Hz) reports the counters, the tick mode, whether the phase is locked and
the age of the joint state used by the steps of the last second (median and max, from its
arrival in this process).

Until it has both a joint state and a reference the node publishes nothing (the driver holds
0 V). Adaptive states, when the data is not trustworthy (``docs/rules.md``):

* joint state older than ``state_timeout`` (``rules.Watchdog``): the node stops
  commanding (publishes nothing: the driver's ``command_timeout`` watchdog brings the
  motors to 0 V) and freezes adaptation (``freeze(True)``: Theta, eps_hat and the PID
  integral are held, not zeroed). When fresh joint states come back, control resumes by
  itself from the held states; the rate / acceleration estimators restart from the new
  angle so the gap does not look like a jump.
* the driver reports ESTOP or FAULT on ``diagnostics``: adaptation is frozen (commands are
  still published; the driver rejects them) until it reports ACTIVE again. The same while
  it reports ``rig_at_rest`` False (a real rig holds 0 V after its angles were zeroed until
  the beam has been at rest): what the controller would learn then, the motors never got.
* a reference that stops is held. ``~/reset`` zeroes the adaptive states (or PID
  integrals). A restarted controller process starts from zero states.

The commands saturate at ``u_limit`` until the driver's diagnostics report its own limit,
then at the driver's: the two cannot silently differ. Every gain is a parameter
(``afc.<axis>.<gain>``, ``pid.<axis>.<gain>``) and live: an accepted change calls the core's
``set_gains``. Changing ``controller`` starts the other
controller from zero states. An exception in a callback is logged and counted, and the tick
publishes nothing (the driver's watchdog stops the motors); the node keeps running.
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from trms_afc.schema import interfaces
from trms_afc.schema import controller_parameters
from trms_afc.ros import messages
from trms_afc.safety import rules
from trms_afc.control.controllers import make_controller
from trms_afc.ros.node_parameters import declare_from_schema
from trms_afc.ros.node_parameters import start_arguments
from trms_afc.ros.callbacks import CallbackGuard
from trms_afc.ros.executor import spin_node
from trms_afc.ros.phase_lock import AgeRing
from trms_afc.ros.phase_lock import percentile
from trms_afc.ros.phase_lock import PhaseLock
from trms_afc.safety.rules import WatchdogStatus

DIAGNOSTICS_PERIOD = 1.0   # [s]
WARN_THROTTLE = 1.0        # [s]
# A tick this long after the previous one: the process did not run (counted as a stall), long
# enough to trip a driver watchdog of twice as much (the default command_timeout is 0.1 s).
STALLED_TICK = 0.05        # [s]
# tick_mode arrival: how often the timer looks for joint states that stopped (at most half of
# state_timeout), since no joint_states callback runs to notice.
SUPERVISION_PERIOD = 0.02  # [s]
AGE_RING = 4096            # steps whose joint-state age is kept: 2 s at the highest rate_hz
MIN_DELAY_NS = 1000        # a timer period of 0 would make rcl's timer ready at every wait
STATE_VALUES = interfaces.STATE_SLOTS * len(interfaces.JOINT_NAMES)


def stamp_seconds(stamp) -> float:
    """Return a builtin_interfaces/Time as seconds (0.0 = unstamped)."""
    return stamp.sec + 1e-9 * stamp.nanosec


class AfcController(Node):
    """Closes the loop: joint_states + reference -> voltage_command."""

    def __init__(self, **node_kwargs):
        super().__init__(interfaces.CONTROLLER, **node_kwargs)
        self.params = declare_from_schema(self, controller_parameters.CONTROLLER_PARAMS,
                                          check=controller_parameters.check_controller,
                                          on_change=self._on_parameters,
                                          argv=start_arguments(node_kwargs))
        self.u_limit = self.params['u_limit']   # the driver's, once it reports it
        self.controller = self._make_controller()
        self.counters = {'ticks': 0, 'steps': 0, 'commands': 0, 'states': 0, 'stale_ticks': 0,
                         'stale_episodes': 0, 'stale_episodes_self_stalled': 0,
                         'stalled_ticks': 0, 'dropped_joint_states': 0,
                         'reordered_joint_states': 0, 'old_joint_states': 0,
                         'dropped_references': 0, 'malformed_diagnostics': 0,
                         'non_finite_commands': 0,
                         'callback_errors': 0}
        self.measurement = None   # {axis: (angle, rate, acc)} of the last valid joint state
        self.measurement_time = None   # its arrival (time.monotonic()) [s]
        self.reference = None     # {axis: (r, r', r'')} of the last valid reference
        self.state_watchdog = rules.Watchdog(self.params['state_timeout'])
        self.stamp_order = rules.StampOrder()
        self.driver_state = rules.DriverState.ACTIVE.value  # as the driver last reported
        self.rig_at_rest = True    # as the driver last reported (a real rig: False at first)
        self.period = 1.0 / self.params['rate_hz']
        self.phase = PhaseLock(self.period, self._lead(), self.params['phase_gain'])
        self.arrival_mode = False
        self._last_step = self._last_timer = time.monotonic()
        self._next_state = 0.0     # when ~/state is next due (time.monotonic()) [s]
        self.step_ages = AgeRing(AGE_RING)   # joint-state age of each step, read at 1 Hz
        self._command_msg = messages.float_array((0.0, 0.0))
        self._state_msgs = {}      # controller kind -> its ~/state message, layout built once
        role = interfaces.CONTROLLER
        self._command_pub = messages.create_publisher(self, role, Float64MultiArray,
                                                      'voltage_command')
        self._state_pub = messages.create_publisher(self, role, Float64MultiArray, '~/state')
        self._diagnostics_pub = messages.create_publisher(self, role, messages.DiagnosticArray,
                                                          'diagnostics')
        self.guard = CallbackGuard(self, self._on_callback_error)
        g = self.guard.wrap
        self._joint_sub = messages.create_subscription(
            self, JointState, 'joint_states', g(self._on_joint_state))
        self._reference_sub = messages.create_subscription(
            self, JointState, 'reference', g(self._on_reference))
        self._driver_sub = messages.create_subscription(
            self, DiagnosticArray, 'diagnostics', g(self._on_diagnostics))
        self.create_service(Trigger, '~/reset', g(self._on_reset))
        # The steady clock is what time.monotonic() reads, so the delays PhaseLock plans from
        # monotonic times are the timer's; the node's ROS clock is wall time, which can jump.
        self._tick_timer = self.create_timer(self.period, g(self._on_tick),
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer_period_ns = self._tick_timer.timer_period_ns
        self._arm_tick_timer()
        self.create_timer(DIAGNOSTICS_PERIOD, g(self._on_diagnostics_tick))
        # One step of a scratch controller loads the compiled kernels (numba, 0.15 s)
        # now, while discovery goes on, not at the first joint state.
        self._make_controller().step(0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self.period)
        self.get_logger().info(
            f'{self.controller.kind} controller at {self.params["rate_hz"]:g} Hz, '
            f'tick_mode {self.params["tick_mode"]}')

    def _on_callback_error(self, name: str, err: BaseException) -> str:
        self.counters['callback_errors'] += 1
        return f'nothing published this time; {type(err).__name__}: {err}'

    def _make_controller(self):
        kind = self.params['controller']
        return make_controller(kind, controller_parameters.gains(self.params, kind), self.u_limit)

    def _lead(self) -> float:
        # check_controller allows up to 0.5 / rate_hz; PhaseLock compares with 0.5 * period,
        # which may differ from it in the last bit.
        return min(self.params['phase_lead'], 0.5 * self.period)

    def _arm_tick_timer(self) -> None:
        """Run the tick timer as ``tick_mode`` asks: control ticks, or watchdog checks only."""
        self.arrival_mode = self.params['tick_mode'] == 'arrival'
        if self.arrival_mode:
            period = max(self.period,
                         min(SUPERVISION_PERIOD, 0.5 * self.params['state_timeout']))
        else:
            period = self.period
            self.phase.unlock()
        self._timer_period_ns = max(MIN_DELAY_NS, int(period * 1e9))
        self._rearm(period)

    def _rearm(self, delay: float) -> None:
        """Make the tick timer fire ``delay`` s from now, then every nominal period."""
        timer = self._tick_timer
        timer.timer_period_ns = max(MIN_DELAY_NS, int(delay * 1e9))
        timer.reset()   # rcl: next call = now + period
        # Back to the nominal period: a tick that fails before re-arming leaves a plain timer.
        timer.timer_period_ns = self._timer_period_ns

    def _parse(self, msg: JointState, topic: str, counter: str):
        axes, reason = messages.axes(msg)
        if axes is None:
            self._count_drop(counter, f'dropped {topic} ({reason})')
        return axes

    def _count_drop(self, counter: str, text: str) -> None:
        self.counters[counter] += 1
        self.get_logger().warn(f'{text}; {self.counters[counter]} so far',
                               throttle_duration_sec=WARN_THROTTLE)

    def _on_joint_state(self, msg: JointState) -> None:
        now = time.monotonic()
        axes = self._parse(msg, 'joint_states', 'dropped_joint_states')
        if axes is None:
            return
        stamp = stamp_seconds(msg.header.stamp)
        if stamp > 0.0:
            age = self.get_clock().now().nanoseconds * 1e-9 - stamp
            if age > self.params['state_timeout']:
                self._count_drop('old_joint_states',
                                 f'dropped a joint state stamped {age:.3f} s ago')
                return
        if not self.stamp_order.accept(stamp):
            self._count_drop('reordered_joint_states',
                             'dropped a joint state stamped before the last one used')
            return
        self.measurement = axes
        self.measurement_time = now
        self.state_watchdog.feed(now)
        self.phase.arrival(now)
        if self.arrival_mode:
            self._step(now, 0.0)

    def _on_reference(self, msg: JointState) -> None:
        axes = self._parse(msg, 'reference', 'dropped_references')
        if axes is not None:
            self.reference = axes

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        report = messages.driver_report(msg)
        if report is None:
            return
        if report.malformed:
            self._count_drop('malformed_diagnostics',
                             f"ignored the driver's {', '.join(report.malformed)}")
        if report.rig_at_rest is not None:
            self.rig_at_rest = report.rig_at_rest
        if report.state is not None:
            self.driver_state = report.state
        if report.u_limit is not None:
            self._follow_u_limit(report.u_limit)

    def _follow_u_limit(self, driver_limit: float) -> None:
        """Saturate at the driver's voltage limit: the two can never silently differ."""
        if driver_limit != self.u_limit:
            self.get_logger().warn(
                f"u_limit {self.u_limit:g} V differs from the driver's {driver_limit:g} V: "
                "saturating at the driver's")
            self.u_limit = driver_limit
            self.controller.set_u_limit(driver_limit)

    def _on_tick(self) -> None:
        now = time.monotonic()
        gap = now - self._last_timer
        self._last_timer = now
        if self.arrival_mode:
            self.counters['stalled_ticks'] += gap >= self._timer_period_ns * 1e-9 + STALLED_TICK
            self._watch(now, gap)
            return
        # Re-armed before the step, so that the step's own run time does not delay the next.
        self._rearm(self.phase.tick(now) - (time.monotonic() - now))
        self.counters['stalled_ticks'] += gap >= STALLED_TICK
        self._step(now, gap)

    def _watch(self, now: float, own_gap: float) -> bool:
        """Check the joint-state watchdog; return whether the measurement may be used."""
        status = self.state_watchdog.check(now)
        if status is WatchdogStatus.TRIPPED:
            self.counters['stale_episodes'] += 1
            age = self.state_watchdog.age(now)
            own = rules.stalled_by_itself(own_gap, age)
            self.counters['stale_episodes_self_stalled'] += own
            self.stamp_order.forget()
            self.get_logger().warn(
                f'no fresh joint_states for {age * 1e3:.0f} ms ('
                + (f'this node did not run for {own_gap * 1e3:.0f} ms' if own else
                   'they stopped coming') + '): not commanding (the driver goes to 0 V), '
                'adaptation frozen')
        elif status is WatchdogStatus.RECOVERED:
            self.controller.restart_estimators()
            self.phase.unlock()   # a restarted driver ticks at a phase of its own
            self.get_logger().info('joint_states back: control resumes from the held states')
        return self.state_watchdog.usable(status)

    def _step(self, now: float, own_gap: float) -> None:
        """Step the controller on the newest joint state and publish the command."""
        dt = min(now - self._last_step, self.params['max_dt'])
        self._last_step = now
        self.counters['ticks'] += 1
        usable = self._watch(now, own_gap)
        if self.measurement is None or self.reference is None:
            return
        if not usable:
            self.counters['stale_ticks'] += 1
            return
        self.controller.freeze(self.driver_state != rules.DriverState.ACTIVE.value
                               or not self.rig_at_rest)
        m, r = self.measurement, self.reference
        volts, terms = self.controller.step(m['pitch'][0], m['yaw'][0], r['pitch'], r['yaw'], dt)
        self.counters['steps'] += 1
        self.step_ages.add(now - self.measurement_time)
        u_main, u_tail = volts
        if not (math.isfinite(u_main) and math.isfinite(u_tail)):
            self._count_drop('non_finite_commands', f'not publishing a non-finite command {volts}')
            return
        data = self._command_msg.data
        data[0] = u_main
        data[1] = u_tail
        self._command_pub.publish(self._command_msg)
        self.counters['commands'] += 1
        # Half a control period of slack: a tick that jitters early still takes its turn.
        if now + 0.5 * self.period >= self._next_state:
            self._publish_state(now, terms)

    def _publish_state(self, now: float, terms) -> None:
        state_period = 1.0 / self.params['state_rate_hz']
        self._next_state += state_period
        if self._next_state <= now:   # behind (the first one, or after a pause): no burst
            self._next_state = now + state_period
        kind = self.controller.kind
        msg = self._state_msgs.get(kind)
        if msg is None:
            msg = self._state_msgs[kind] = messages.float_array(
                (0.0,) * STATE_VALUES, interfaces.state_labels(kind),
                rows=len(interfaces.JOINT_NAMES))
        msg.data = interfaces.state_values(kind, terms)
        self._state_pub.publish(msg)
        self.counters['states'] += 1

    def _on_diagnostics_tick(self) -> None:
        ages = self.step_ages.drain()
        values = dict(self.counters, controller=self.controller.kind,
                      tick_mode=self.params['tick_mode'],
                      phase_locked=self.phase.locked and not self.arrival_mode,
                      step_age_p50_ms=f'{percentile(ages, 0.5) * 1e3:.3f}',
                      step_age_max_ms=f'{percentile(ages, 1.0) * 1e3:.3f}',
                      has_joint_state=self.measurement is not None,
                      has_reference=self.reference is not None,
                      joint_state_age_ms=f'{self.state_watchdog.age(time.monotonic()) * 1e3:.1f}',
                      adapting=all(a.adapting for a in self.controller.axes),
                      driver_state=self.driver_state, u_limit=f'{self.u_limit:g}')
        self._diagnostics_pub.publish(messages.diagnostics(
            self, interfaces.CONTROLLER, self.get_clock().now().to_msg(), values))

    def _on_reset(self, request, response):
        self.controller.reset()
        response.success = True
        response.message = f'{self.controller.kind} adaptive/integral states zeroed'
        return response

    def _on_parameters(self, changes) -> None:
        kind = self.params['controller']
        if 'controller' in changes and kind != self.controller.kind:
            self.controller = self._make_controller()
            self.get_logger().info(f'switched to the {kind} controller')
        elif any(name.startswith(kind + '.') for name in changes):
            self._set_gains(kind)
        if 'state_timeout' in changes:
            self.state_watchdog.timeout = self.params['state_timeout']
        if 'phase_lead' in changes:
            self.phase.set_lead(self._lead())
        if 'phase_gain' in changes:
            self.phase.set_gain(self.params['phase_gain'])
        if 'tick_mode' in changes or ('state_timeout' in changes and self.arrival_mode):
            self._arm_tick_timer()
        if 'state_rate_hz' in changes:
            self._next_state = 0.0

    def _set_gains(self, kind: str) -> None:
        new = controller_parameters.gains(self.params, kind)
        for axis, axis_gains in zip(self.controller.axes,
                                    (getattr(new, a) for a in interfaces.JOINT_NAMES)):
            axis.set_gains(axis_gains)


def main(args=None):
    """Run ``afc_controller``."""
    return spin_node(AfcController, args)


if __name__ == '__main__':
    raise SystemExit(main())
