"""
``reference_generator``: per-axis reference trajectories through the core prefilter.

A timer at ``rate_hz`` samples one ``reference.AxisReference`` per axis (raw shape from
``pitch.*`` / ``yaw.*``, 3rd-order prefilter of ``prefilter_bandwidth``, clamped to
``simulation.PITCH_RANGE`` / ``YAW_RANGE``) at t = time since start (or since ``~/restart``),
with the measured dt, and publishes ``reference`` (sensor_msgs/JointState, names [pitch,
yaw]: position = desired angle [rad], velocity = its rate [rad/s], effort = its acceleration
[rad/s^2]).

Every shape parameter and the bandwidth are live: the new shape is filtered from the current
prefilter state, so a change never makes the reference jump. The prefilter starts at the raw
reference at t = 0 (the offset), clamped to the range. The published position is clamped to
the range once more (``rules.clamp``), so no value outside the rig's angle range and no
non-finite value can be published whatever the filter state; an exception in a callback is
logged and that sample is skipped (the node keeps running).

With ``hold_until_restart`` the clock stays at t = 0 until the first ``~/restart``:
``trms_bringup`` restarts it when the loop has closed, and a reference that had already run
while the nodes found each other would be blended back from where it was, a bump at the
start of the recorded run. While the driver reports ``rig_at_rest`` False on
``diagnostics`` (a real rig holds 0 V after its angles were zeroed until the beam has been
at rest), the clock is held at t = 0 too: the references start when the rig can follow
them, not during the wait.
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from trms_afc.schema import interfaces
from trms_afc.physics.plant import ANGLE_RANGES
from trms_afc.schema import reference_parameters
from trms_afc.ros import messages
from trms_afc.safety import rules
from trms_afc.control.reference import AxisReference
from trms_afc.control.reference import raw_reference
from trms_afc.ros.node_parameters import declare_from_schema
from trms_afc.ros.node_parameters import start_arguments
from trms_afc.ros.callbacks import CallbackGuard
from trms_afc.ros.executor import spin_node


class ReferenceGenerator(Node):
    """Publishes the prefiltered pitch and yaw references."""

    def __init__(self, **node_kwargs):
        super().__init__(interfaces.REFERENCE, **node_kwargs)
        self.params = declare_from_schema(self, reference_parameters.REFERENCE_PARAMS,
                                          check=reference_parameters.check_reference,
                                          on_change=self._on_parameters,
                                          argv=start_arguments(node_kwargs))
        # The publisher first: its discovery goes on while the first kernel call below
        # loads numba's numpy support and the cached kernels (0.15 s).
        self._pub = messages.create_publisher(self, interfaces.REFERENCE, JointState,
                                              'reference')
        self._msg = messages.joint_state(self.get_clock().now().to_msg(), (0.0, 0.0),
                                         (0.0, 0.0), (0.0, 0.0))
        self.axes = {}
        for axis in interfaces.JOINT_NAMES:
            spec = reference_parameters.reference_spec(self.params, axis)
            lo, hi = ANGLE_RANGES[axis]
            self.axes[axis] = AxisReference(spec, self.params['prefilter_bandwidth'],
                                            initial=min(max(raw_reference(spec, 0.0), lo), hi),
                                            limits=(lo, hi))
        self._start = time.monotonic()
        self._last_tick = self._start
        self.rig_waiting = False   # the driver reports a rig not yet at rest: clock held at 0
        self.held = self.params['hold_until_restart']   # clock held at 0 until ~/restart
        self.guard = CallbackGuard(self, lambda name, err: f'{type(err).__name__}: {err}')
        g = self.guard.wrap
        self.create_service(Trigger, '~/restart', g(self._on_restart))
        messages.create_subscription(self, DiagnosticArray, 'diagnostics',
                                     g(self._on_diagnostics))
        self.create_timer(1.0 / self.params['rate_hz'], g(self._on_tick))

    def sample(self, now: float):
        """Return [(r, r', r'') per axis] at ``now``, positions clamped to the axis ranges."""
        dt = now - self._last_tick
        self._last_tick = now
        out = []
        for axis in interfaces.JOINT_NAMES:
            lo, hi = ANGLE_RANGES[axis]
            r, dr, ddr, _ = self.axes[axis].sample(now - self._start, dt)
            if not (math.isfinite(dr) and math.isfinite(ddr)):
                dr = ddr = 0.0
            out.append((rules.clamp(r, lo, hi), dr, ddr))
        return out

    @property
    def time(self) -> float:
        """Return the reference time: seconds since start or the last ``~/restart``."""
        return time.monotonic() - self._start

    def _on_tick(self) -> None:
        now = time.monotonic()
        if self.rig_waiting or self.held:
            self._start = now
        pitch, yaw = self.sample(now)   # in the order of JOINT_NAMES
        self._pub.publish(messages.write_joint_state(
            self._msg, self.get_clock().now().nanoseconds, (pitch[0], yaw[0]),
            (pitch[1], yaw[1]), (pitch[2], yaw[2])))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        report = messages.driver_report(msg)
        at_rest = None if report is None else report.rig_at_rest
        if at_rest is None:
            return
        if not at_rest and not self.rig_waiting:
            self.restart_clock()
        self.rig_waiting = not at_rest

    def restart_clock(self) -> None:
        """Start the shapes again at t = 0, blended in from where the references are."""
        self._start = time.monotonic()
        for ref in self.axes.values():
            ref.restart()

    def _on_restart(self, request, response):
        self.held = False
        self.restart_clock()
        response.success = True
        response.message = 'reference clock restarted at t = 0'
        return response

    def _on_parameters(self, changes) -> None:
        for axis, ref in self.axes.items():
            if any(name.startswith(axis + '.') for name in changes):
                ref.spec = reference_parameters.reference_spec(self.params, axis)
        if 'prefilter_bandwidth' in changes:
            for ref in self.axes.values():
                ref.filter.bandwidth = self.params['prefilter_bandwidth']


def main(args=None):
    """Run ``reference_generator``."""
    return spin_node(ReferenceGenerator, args)


if __name__ == '__main__':
    raise SystemExit(main())
