"""
Integration: the three nodes as separate processes (sim backend), tracking under wind.

The processes are started by ``bringup.start_children`` (what ``trms_bringup`` runs) in the
test's domain and namespace; an in-test ``TrmsMonitor`` records the loop. The run: wind on
through ``~/enable_wind``, reference clock restarted, pitch step of 0.2 rad at 1 s and a yaw
sine of 0.4 rad / 20 s from 1 s; at 9 s a bad gain is sent through the controller's
rcl_interfaces SetParameters service and malformed commands are published to the driver.

Bounds, on the sensed angle minus the published reference from 8 s to the end. Measured with
the default gains of 2026-12-12 (round 1: 5 runs, 2 of them with a CPU hog on one of the 2
cores; round 3, commit 923291b: 8 runs): max |e| pitch 0.059-0.070 rad, yaw 0.018-0.025 rad;
RMS 0.029-0.034 and 0.0076-0.0101 rad; mean |w_pitch| 0.146 N m at a mean wind of 4.2 m/s.
With the AFC of round 10 (docs/tuning.md), which trades yaw on a sine for pitch, 5 runs
(one of them in CI): max |e| pitch 0.047-0.054 rad, yaw 0.028-0.050 rad; RMS 0.0171-0.0182
and 0.0128-0.0224 rad. The limits leave at least 1.8x margin over both. One CI run at
04b2cd2, its driver late on 815 of 8170 ticks (10 %), gave yaw max |e|
0.0955 rad with rms 0.0299: a peak is what load moves most, so yaw's peak bound is 0.12 rad
(pitch's is 0.13) and its rms bound stays 0.04.
"""

import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger

from trms_afc.tools import bringup
from trms_afc.ros import messages
from trms_afc.ros.executor import make_executor
from trms_afc.ros.executor import spin
from trms_afc.nodes.trms_monitor import TrmsMonitor

REFERENCE_ARGS = ['--pitch-kind', 'step', '--pitch-amplitude', '0.2', '--pitch-start', '1.0',
                  '--yaw-kind', 'sine', '--yaw-amplitude', '0.4', '--yaw-period', '20.0',
                  '--yaw-start', '1.0']
SETTLE = 8.0         # [s] after the reference restart
INJECT_AT = 9.0      # [s] bad parameter and malformed commands
RUN = 16.0           # [s]
MAX_ERROR = {'pitch': 0.13, 'yaw': 0.12}    # [rad]
RMS_ERROR = {'pitch': 0.06, 'yaw': 0.04}    # [rad]
MIN_PITCH_TORQUE = 0.05                      # [N m] mean |w_pitch| with the fan on (~0.12)


def _double(name: str, value: float) -> ParameterMsg:
    return ParameterMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                        double_value=value))


@pytest.fixture
def rig(ros_context, ros_env, tmp_path):
    """Yield the three node processes, and a monitor + probe on one executor here."""
    args = bringup.parse_args(['--namespace', ros_env.namespace, '--out', str(tmp_path)]
                              + REFERENCE_ARGS)
    children = bringup.start_children(args, bringup.overrides(args), tmp_path / 'logs')
    monitor = TrmsMonitor(printer=None, context=ros_context, namespace=ros_env.namespace)
    probe = rclpy.create_node('probe', context=ros_context, namespace=ros_env.namespace)
    executor = make_executor(ros_context)
    executor.add_node(monitor)
    executor.add_node(probe)
    rig = {'children': children, 'monitor': monitor, 'probe': probe, 'executor': executor,
           'logs': tmp_path / 'logs'}
    try:
        yield rig
    finally:
        rig['codes'] = bringup.stop_children(children, timeout=5.0)
        monitor.destroy_node()
        probe.destroy_node()


def _spin(rig, until, timeout):
    deadline = time.monotonic() + timeout
    spin(rig['executor'], until=lambda: until() or time.monotonic() > deadline or any(
        c.poll() is not None for c in rig['children'].values()), slice_sec=0.02)
    dead = {n: c.returncode for n, c in rig['children'].items() if c.poll() is not None}
    assert not dead, f'node processes exited: {dead}'
    return until()


def test_three_processes_track_under_wind(rig):
    monitor, probe, executor = rig['monitor'], rig['probe'], rig['executor']
    diagnostics = {}
    probe.create_subscription(
        DiagnosticArray, 'diagnostics',
        lambda msg: diagnostics.update({s.name: {kv.key: kv.value for kv in s.values}
                                        for s in msg.status}), 10)
    assert _spin(rig, monitor.ready, 30.0), f'loop did not close; seen {monitor.seen}'

    wind = bringup.call_service(executor, monitor.wind_client, SetBool.Request(data=True))
    assert wind is not None and wind.success, wind
    restart = bringup.call_service(executor, monitor.restart_client, Trigger.Request())
    assert restart is not None and restart.success
    monitor.start_recording()

    _spin(rig, lambda: monitor.elapsed >= INJECT_AT, INJECT_AT + 5.0)
    set_params = probe.create_client(SetParameters, 'afc_controller/set_parameters')
    answer = bringup.call_service(executor, set_params, SetParameters.Request(parameters=[
        _double('afc.pitch.lam', -1.0),
        ParameterMsg(name='controller', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value='lqr'))]))
    assert answer is not None and [r.successful for r in answer.results] == [False, False]
    assert 'afc.pitch.lam' in answer.results[0].reason       # rclpy's range check
    assert 'not one of' in answer.results[1].reason          # the schema's choices
    commands = probe.create_publisher(Float64MultiArray, 'voltage_command',
                                      messages.PUBLISHER_QOS['stream'])
    # Best effort, depth 1, beside the controller's 500 Hz stream: a malformed message is
    # only sure to reach the driver once matched, and may be overwritten before it is taken,
    # so the three are sent again until the driver has counted one.
    assert _spin(rig, lambda: commands.get_subscription_count() > 0, 10.0)
    driver_name = f'{monitor.get_namespace()}/trms_driver'

    def dropped():
        return int(diagnostics.get(driver_name, {}).get('dropped_commands', 0))
    deadline = time.monotonic() + 10.0
    while dropped() < 1 and time.monotonic() < deadline:
        for data in ([5.0], [float('nan'), 0.0], [1.0, 2.0, 3.0]):
            commands.publish(Float64MultiArray(data=data))
            _spin(rig, lambda: False, 0.02)

    _spin(rig, lambda: monitor.elapsed >= RUN, RUN + 5.0)
    assert _spin(rig, lambda: dropped() >= 1, 3.0), diagnostics.get(driver_name)

    s = monitor.series()
    settled = s['t'] >= SETTLE
    report = []
    for axis in ('pitch', 'yaw'):
        e = np.abs(s[f'ref_{axis}'][settled] - s[axis][settled])
        report.append(f'{axis}: max |e| {e.max():.4f} rad, rms {np.sqrt(np.mean(e * e)):.4f}')
        assert e.max() < MAX_ERROR[axis], report
        assert np.sqrt(np.mean(e * e)) < RMS_ERROR[axis], report
    w_pitch = np.abs(s['w_pitch'][settled])
    report.append(f'mean |w_pitch| {w_pitch.mean():.3f} N m, '
                  f'wind {s["wind_speed"][settled].mean():.2f} m/s')
    print('\n' + '; '.join(report))
    assert w_pitch.mean() > MIN_PITCH_TORQUE, report
    assert s['ref_pitch'][-1] == pytest.approx(0.2, abs=1e-3)

    codes = bringup.stop_children(rig['children'], timeout=5.0)
    hung = {name: (rig['logs'] / f'{name}.log').read_text()[-3000:]
            for name, code in codes.items() if code != 0}
    assert codes == {name: 0 for name in codes}, (codes, hung)
    assert 'backend stopped at 0 V' in (rig['logs'] / 'trms_driver.log').read_text()
