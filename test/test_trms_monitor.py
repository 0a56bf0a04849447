"""Tests of trms_afc.nodes.trms_monitor: the status line and the sampled series."""

import io

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from sensor_msgs.msg import JointState

from trms_afc.nodes import trms_monitor
from trms_afc.nodes.trms_monitor import TrmsMonitor
from trms_afc.ros import messages


def test_the_status_line_names_what_it_waits_for_until_data_comes(ros_context):
    monitor = TrmsMonitor(printer=None, context=ros_context, namespace='/rig1')
    try:
        assert monitor.status_line() == (
            'waiting for joint_states on /rig1/joint_states, reference on /rig1/reference, '
            'voltage_command on /rig1/voltage_command ...')
        monitor._on_joint_states(messages.joint_state(JointState().header.stamp, (0.1, 0.2),
                                                      (0.0, 0.0), (1.5, -0.5)))
        assert monitor.status_line().startswith('waiting for reference on /rig1/reference')
        monitor._on_reference(messages.joint_state(JointState().header.stamp, (0.3, 0.4),
                                                   (0.0, 0.0)))
        monitor._on_command(messages.float_array((2.0, -1.0)))
        line = monitor.status_line()
        assert 'nan' not in line.split('| wind')[0], line
        assert 'pitch +0.100 (ref +0.300)' in line and 'applied +1.50 -0.50' in line
    finally:
        monitor.destroy_node()


def test_the_loop_is_not_closed_while_the_driver_waits_for_the_beam_at_rest(ros_context):
    monitor = TrmsMonitor(printer=None, context=ros_context, namespace='/rig1')
    try:
        monitor._on_joint_states(messages.joint_state(JointState().header.stamp, (0.1, 0.2),
                                                      (0.0, 0.0), (0.0, 0.0)))
        monitor._on_reference(messages.joint_state(JointState().header.stamp, (0.3, 0.4),
                                                   (0.0, 0.0)))
        monitor._on_command(messages.float_array((2.0, -1.0)))
        assert monitor.ready()

        def driver_says(at_rest: str) -> None:
            monitor._on_diagnostics(DiagnosticArray(status=[DiagnosticStatus(
                hardware_id='trms_driver', values=[KeyValue(key='rig_at_rest',
                                                            value=at_rest)])]))
        driver_says('False')
        assert not monitor.ready()
        assert monitor.status_line() == ('waiting for the beam at rest (the driver holds 0 V '
                                         'until then) ...')
        driver_says('True')
        assert monitor.ready()
    finally:
        monitor.destroy_node()


class FakeStdout(io.StringIO):
    """A stdout that says whether it is a terminal."""

    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        """Return what it was told."""
        return self.tty


def test_print_status_rewrites_one_line_on_a_terminal_and_prints_lines_otherwise(
        monkeypatch):
    for tty, expected in ((True, '\ra\033[K\rb\033[K'), (False, 'a\nb\n')):
        out = FakeStdout(tty)
        monkeypatch.setattr(trms_monitor.sys, 'stdout', out)
        trms_monitor.print_status('a')
        trms_monitor.print_status('b')
        assert out.getvalue() == expected
