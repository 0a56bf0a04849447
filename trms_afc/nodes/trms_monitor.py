"""
``trms_monitor``: watches a running rig, prints a status line and records the run.

Subscribes ``joint_states``, ``reference``, ``voltage_command``, ``wind_speed``,
``disturbance`` and ``diagnostics`` (for the controller's kind; all best effort, depth 1,
like every subscription of the package), prints
one status line (time, angles, references, voltages, wind) at ``status_hz`` and, once
``start_recording`` is called, samples the latest values at ``sample_hz`` into ``series()``
(the keys of ``simulation.SERIES`` that a rig can observe). ``trms_bringup`` uses it; run
alone (``python -m trms_afc.nodes.trms_monitor``) it just prints the status line.
"""

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger

from trms_afc.schema import interfaces
from trms_afc.ros import messages
from trms_afc.ros.executor import spin_node

LOOP_TOPICS = ('joint_states', 'reference', 'voltage_command')   # a closed loop has them all
RECORDED = ('t', 'ref_pitch', 'ref_yaw', 'pitch', 'yaw', 'u_main', 'u_tail', 'applied_main',
            'applied_tail', 'wind_speed', 'w_pitch', 'w_yaw')


def print_status(line: str) -> None:
    """Print ``line`` in place on a terminal, one line each otherwise."""
    if sys.stdout.isatty():
        sys.stdout.write('\r' + line + '\033[K')
    else:
        sys.stdout.write(line + '\n')
    sys.stdout.flush()


class TrmsMonitor(Node):
    """Latest values of the rig's topics, a status line and a sampled recording."""

    def __init__(self, sample_hz: float = 50.0, status_hz: float = 4.0, printer=print_status,
                 **node_kwargs):
        super().__init__(interfaces.MONITOR, **node_kwargs)
        self.latest = {name: float('nan') for name in RECORDED[1:]}
        self.seen = set()
        self.rows = []
        self.controller_kind = ''  # as the controller reports it on diagnostics
        self.rig_waiting = False   # the driver reports a rig not yet at rest (rig_at_rest)
        self._t0 = None
        self._printer = printer
        self.wind_client = self.create_client(SetBool, f'{interfaces.DRIVER}/enable_wind')
        self.restart_client = self.create_client(Trigger, f'{interfaces.REFERENCE}/restart')
        for msg_type, name, callback in (
                (JointState, 'joint_states', self._on_joint_states),
                (JointState, 'reference', self._on_reference),
                (Float64MultiArray, 'voltage_command', self._on_command),
                (Float64, 'wind_speed', self._on_wind_speed),
                (Float64MultiArray, 'disturbance', self._on_disturbance),
                (DiagnosticArray, 'diagnostics', self._on_diagnostics)):
            messages.create_subscription(self, msg_type, name, callback)
        self.create_timer(1.0 / sample_hz, self._on_sample)
        if printer is not None and status_hz > 0.0:
            self.create_timer(1.0 / status_hz, self._on_status)

    def _store(self, topic: str, **values) -> None:
        self.latest.update(values)
        self.seen.add(topic)

    def _on_joint_states(self, msg: JointState) -> None:
        axes, _ = messages.axes(msg)
        if axes is not None:
            self._store('joint_states', pitch=axes['pitch'][0], yaw=axes['yaw'][0],
                        applied_main=axes['pitch'][2], applied_tail=axes['yaw'][2])

    def _on_reference(self, msg: JointState) -> None:
        axes, _ = messages.axes(msg)
        if axes is not None:
            self._store('reference', ref_pitch=axes['pitch'][0], ref_yaw=axes['yaw'][0])

    def _on_command(self, msg: Float64MultiArray) -> None:
        volts, _ = interfaces.parse_voltage_command(msg.data)
        if volts is not None:
            self._store('voltage_command', u_main=volts[0], u_tail=volts[1])

    def _on_wind_speed(self, msg: Float64) -> None:
        self._store('wind_speed', wind_speed=msg.data)

    def _on_disturbance(self, msg: Float64MultiArray) -> None:
        if len(msg.data) == 2:
            self._store('disturbance', w_pitch=msg.data[0], w_yaw=msg.data[1])

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        controller = messages.status_values(msg, interfaces.CONTROLLER)
        if controller is not None:
            self.controller_kind = controller.get('controller', self.controller_kind)
        report = messages.driver_report(msg)
        if report is not None and report.rig_at_rest is not None:
            self.rig_waiting = not report.rig_at_rest

    def ready(self) -> bool:
        """Tell whether the loop is closed: angles, references, commands flow, rig at rest."""
        return set(LOOP_TOPICS) <= self.seen and not self.rig_waiting

    @property
    def recording(self) -> bool:
        """Tell whether ``start_recording`` was called (the run has started)."""
        return self._t0 is not None

    @property
    def elapsed(self) -> float:
        """Return the seconds since ``start_recording`` (0 before)."""
        return 0.0 if self._t0 is None else time.monotonic() - self._t0

    def start_recording(self) -> None:
        """Start (or restart) the recording at t = 0."""
        self.rows = []
        self._t0 = time.monotonic()

    def _on_sample(self) -> None:
        if self._t0 is not None and 'joint_states' in self.seen:
            self.rows.append((self.elapsed,) + tuple(self.latest[k] for k in RECORDED[1:]))

    def series(self, last: float = None):
        """Return the recording (its ``last`` seconds) as ``{name: array}`` (``RECORDED``)."""
        rows = list(self.rows)   # callbacks may append meanwhile (trms_plot --live)
        if last is not None:
            start = self.elapsed - last
            first = next((i for i, r in enumerate(rows) if r[0] >= start), len(rows))
            del self.rows[:first]   # appends only go to the end: these are the old ones
            rows = rows[first:]
        data = np.array(rows, dtype=float).reshape(-1, len(RECORDED))
        return {name: data[:, i] for i, name in enumerate(RECORDED)}

    def waiting_for(self) -> str:
        """Name what the loop still waits for, with its full topic names ('' if nothing)."""
        missing = [f'{t} on {self.resolve_topic_name(t)}' for t in LOOP_TOPICS
                   if t not in self.seen]
        if self.rig_waiting:
            missing.append('the beam at rest (the driver holds 0 V until then)')
        return ', '.join(missing)

    def status_line(self) -> str:
        """Format one line: time, angles and references, voltages, wind (or what is awaited)."""
        waiting = self.waiting_for()
        if waiting:
            return f'waiting for {waiting} ...'
        v = self.latest
        return (f't {self.elapsed:6.1f} s | pitch {v["pitch"]:+.3f} (ref {v["ref_pitch"]:+.3f}) '
                f'| yaw {v["yaw"]:+.3f} (ref {v["ref_yaw"]:+.3f}) rad '
                f'| u {v["u_main"]:+.2f} {v["u_tail"]:+.2f} V (applied {v["applied_main"]:+.2f} '
                f'{v["applied_tail"]:+.2f}) | wind {v["wind_speed"]:4.1f} m/s')

    def _on_status(self) -> None:
        self._printer(self.status_line())


def main(args=None):
    """Run ``trms_monitor`` (status line only)."""
    return spin_node(TrmsMonitor, args)


if __name__ == '__main__':
    raise SystemExit(main())
