"""
``trms_driver``: the rig (a ``rig`` backend) behind its safety rules, as a ROS node.

The logic is ``safety.driver_core.DriverCore``; this node converts messages and calls it.
The rig loop (``safety.rig_loop.RigLoop``: a thread of its own on the steady clock, not a
ROS timer, so no executor or clock can hold it up) ticks at ``rate_hz``: the backend
advances by the measured time, is read, checked and written, and ``joint_states`` carry the
sensed angles with the voltages written in that tick as their effort. Topics, services and
QoS: ``schema.interfaces``; parameters: ``schema.driver_parameters``; rules: ``docs/safety.md``.

Whatever ends the node, ``halt(reason)`` writes 0 V first: ``main()``
(``ros.executor.spin_node``) calls it on SIGINT / SIGTERM / SIGHUP before the executor, the
node or rclpy are torn down, ``destroy_node`` starts with it, and an ``atexit`` hook calls
it when the process ends any other way.
"""

import atexit
import time

from diagnostic_msgs.msg import DiagnosticStatus
import rclpy.logging
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_msgs.msg import Float64
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger

from trms_afc.rig.contract import BackendError
from trms_afc.ros import messages
from trms_afc.ros.callbacks import CallbackGuard
from trms_afc.ros.callbacks import ThrottledLog
from trms_afc.ros.executor import spin_node
from trms_afc.ros.node_parameters import declare_from_schema
from trms_afc.ros.node_parameters import start_arguments
from trms_afc.safety.driver_core import DriverCore
from trms_afc.safety.rig_loop import RigLoop
from trms_afc.safety.rules import DriverState
from trms_afc.schema import interfaces
from trms_afc.schema import driver_parameters

DIAGNOSTICS_PERIOD = 1.0   # [s]
STALL_LIMIT = 5.0          # [s] a rig loop that has not ticked this long is taken as hung
LEVELS = {DriverState.ACTIVE: DiagnosticStatus.OK, DriverState.ESTOP: DiagnosticStatus.WARN,
          DriverState.FAULT: DiagnosticStatus.ERROR}


class TrmsDriver(Node):
    """Steps the backend in real time, publishes what it senses, applies safe commands."""

    def __init__(self, run_loop: bool = True, **node_kwargs):
        """Build the node and open the backend; ``run_loop=False`` leaves ticking to the caller."""
        super().__init__(interfaces.DRIVER, **node_kwargs)
        self.shutdown_trace = []    # (event, monotonic time [s]) of the way out, halt first
        self.params = declare_from_schema(self, driver_parameters.DRIVER_PARAMS,
                                          check=driver_parameters.check_driver,
                                          on_change=self._on_parameters,
                                          argv=start_arguments(node_kwargs))
        p = self.params
        self.backend = driver_parameters.make_backend(p['backend'], params=p)
        self.core = DriverCore(self.backend, driver_parameters.driver_settings(p),
                               ThrottledLog(self.get_logger()),
                               on_state_change=self._publish_diagnostics)
        role = interfaces.DRIVER
        self._joint_pub = messages.create_publisher(self, role, JointState, 'joint_states')
        # Written in place and published every tick (messages.write_joint_state).
        self._joint_msg = messages.joint_state(self.get_clock().now().to_msg(), (0.0, 0.0),
                                               (0.0, 0.0), (0.0, 0.0))
        self._wind_pub = messages.create_publisher(self, role, Float64, 'wind_speed')
        self._disturbance_pub = messages.create_publisher(self, role, Float64MultiArray,
                                                          'disturbance')
        self._diagnostics_pub = messages.create_publisher(self, role, messages.DiagnosticArray,
                                                          'diagnostics')
        self.guard = CallbackGuard(self, self.core.fail, on_shutdown=self.core.stop_motors,
                                   skipped=self._stopping)
        g = self.guard.wrap
        # The rig loop takes voltage_command itself at each tick (``_on_tick``): a callback a
        # command would keep the executor's Python, and with it the GIL, busy at the loop's
        # rate, and delay the loop thread (1 kHz, single executor: 52.81 % of the periods
        # within +/-0.5 ms that way, 85.04 % polled; README, Benchmarks).
        self._command_node, self._command_sub = messages.polled_subscription(
            self, Float64MultiArray, 'voltage_command', g(self._on_voltage_command))
        messages.create_subscription(self, Bool, 'estop', g(self._on_estop_msg))
        self.create_service(SetBool, '~/estop', g(self._on_estop))
        self.create_service(Trigger, '~/reset', g(self._on_reset))
        self.create_service(SetBool, '~/enable_wind', g(self._on_enable_wind))
        self.create_service(Trigger, '~/gust', g(self._on_gust))
        self.create_service(Trigger, '~/jerk', g(self._on_jerk))
        self.rig_loop = RigLoop(1.0 / p['rate_hz'], g(self._on_tick), priority=p['loop_priority'],
                                on_death=lambda err: self.halt(f'rig loop died: {err!r}'))
        self.create_timer(1.0 / p['disturbance_rate_hz'], g(self._on_disturbance_tick))
        self.create_timer(DIAGNOSTICS_PERIOD, g(self._publish_diagnostics))
        # Last: nothing after it can fail and leave the rig open. A missing library, device,
        # card or firmware raises BackendError naming it; main() exits with that message.
        self.backend.open()
        atexit.register(self.halt, 'process exit')
        # The first log call and the first diagnostics publish cost tens of ms or more: here,
        # not in the loop's first ticks, where a serial firmware's 100 ms watchdog would trip.
        self.get_logger().info(
            f'{self.backend.capabilities().description}; {p["rate_hz"]:g} Hz, command_timeout '
            f'{p["command_timeout"]:g} s, slew_rate {p["slew_rate"]:g} V/s')
        if run_loop:
            self.core.begin()
            self._publish_diagnostics()
            self.rig_loop.start()

    def _stopping(self):
        return 'the driver is stopping' if self.core.halted else None

    def running(self) -> bool:
        """Tell whether the rig loop runs and ticked within ``STALL_LIMIT`` (main() checks)."""
        return (self.rig_loop.running
                and time.monotonic() - self.rig_loop.last_tick < STALL_LIMIT)

    def halt(self, reason: str) -> None:
        """0 V on the rig now and for good (``DriverCore.halt``); the loop is told to end."""
        if self.core.halted:
            return
        self.rig_loop.stop(timeout=None)
        locked = self.core.halt(reason)
        stopped_at = time.monotonic()
        self.shutdown_trace.append(('zero_volts', stopped_at))
        rclpy.logging.get_logger(self.get_logger().name).info(
            f'halt ({reason}): 0 V written, backend stopped (monotonic {stopped_at:.6f} s)'
            + ('' if locked else ' (a callback held the lock)'))

    def _on_tick(self, now: float = None) -> None:
        # Stamped when the tick starts, i.e. when the rig is read, not when the publish
        # happens after the write: an identification needs the sample's own time.
        stamp_ns = self.get_clock().now().nanoseconds
        messages.take_queued(self._command_sub, self._command_sub.callback)
        reading = self.core.tick(now)
        if reading is not None:
            # effort: the voltages written to the rig this tick, after every safety rule.
            self._joint_pub.publish(messages.write_joint_state(
                self._joint_msg, stamp_ns, (reading.pitch, reading.yaw),
                (reading.pitch_rate, reading.yaw_rate), self.core.applied))

    def _on_voltage_command(self, msg: Float64MultiArray, arrival: float = None) -> None:
        self.core.command(*interfaces.parse_voltage_command(msg.data), arrival=arrival)

    def _on_estop_msg(self, msg: Bool) -> None:
        self.core.estop_message(bool(msg.data))

    def _on_estop(self, request, response):
        response.success, response.message = self.core.estop(request.data)
        return response

    def _on_reset(self, request, response):
        response.success, response.message = self.core.reset()
        return response

    def _on_enable_wind(self, request, response):
        response.success, response.message = self.core.enable_wind(
            request.data, driver_parameters.wind_params(self.params).describe)
        return response

    def _on_gust(self, request, response):
        return self._inject('gust', driver_parameters.gust, response)

    def _on_jerk(self, request, response):
        return self._inject('jerk', driver_parameters.jerk, response)

    def _inject(self, what: str, build, response):
        ok, event = self.core.inject(what, lambda t: build(self.params, t))
        response.success, response.message = ok, event.describe() if ok else event
        return response

    def _on_disturbance_tick(self) -> None:
        values = self.core.disturbance_values()
        if values is not None:
            self._wind_pub.publish(Float64(data=values[0]))
            self._disturbance_pub.publish(messages.float_array(values[1]))

    def _publish_diagnostics(self) -> None:
        state, message = self.core.state_message()
        self._diagnostics_pub.publish(messages.diagnostics(
            self, interfaces.DRIVER, self.get_clock().now().to_msg(),
            self.core.diagnostics_values(time.monotonic(), self.rig_loop.skipped,
                                         self.rig_loop.scheduling),
            message=message, level=LEVELS[state]))

    def _on_parameters(self, changes) -> None:
        self.core.configure(**driver_parameters.live_settings(self.params, changes))

    def destroy_node(self) -> None:
        """0 V on the rig first (``halt``), then stop the loop, release the rig and ROS."""
        if getattr(self, 'core', None) is not None:
            self.halt('destroy_node')
            if not self.rig_loop.stop(timeout=1.0):
                self.get_logger().error('rig loop still running after 1 s')
            self.shutdown_trace.append(('loop_stopped', time.monotonic()))
            atexit.unregister(self.halt)
            self.backend.safe_stop()
            stopped_at = time.monotonic()
            try:
                self.backend.close()
                self.shutdown_trace.append(('backend_closed', time.monotonic()))
            finally:
                # Not the node's logger: the context may already be shut down (no /rosout).
                rclpy.logging.get_logger(self.get_logger().name).info(
                    f'backend stopped at 0 V (monotonic {stopped_at:.6f} s); state '
                    f'{self.core.safety.state.value}; counters {self.core.counters}')
        if getattr(self, '_command_node', None) is not None:
            self._command_node.destroy_node()     # the loop, its only reader, has stopped
        super().destroy_node()


def main(args=None):
    """Run ``trms_driver``; a backend that cannot open exits with its reason, motors untouched."""
    return spin_node(TrmsDriver, args, fatal=(BackendError,))


if __name__ == '__main__':
    raise SystemExit(main())
