"""In-process tests of the trms_driver node (its own context and domain per test)."""

import math
import os
from pathlib import Path
import subprocess
import sys
import time

from fake_comedi import FakeComedi
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger

from trms_afc.schema import driver_parameters
from trms_afc.schema import interfaces
from trms_afc.ros import messages
from trms_afc.rig.emulator import Emulator
from trms_afc.ros.node_parameters import ParameterError
from trms_afc.ros.executor import spin_node
from trms_afc.ros.executor import SpinThread
from trms_afc.ros.executor import stop_node
from trms_afc.nodes.trms_driver import TrmsDriver

CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'trms_afc.yaml'


@pytest.fixture
def rig(harness):
    """Return the driver under test and the harness (probe node, executor)."""
    driver = harness.add(TrmsDriver(context=harness.context, namespace=harness.namespace))
    return driver, harness


def test_every_parameter_is_declared_with_its_range(rig):
    driver = rig[0]
    for spec in driver_parameters.DRIVER_PARAMS:
        assert driver.get_parameter(spec.name).value == spec.default
        d = driver.describe_parameter(spec.name)
        assert d.read_only == spec.read_only and d.description == spec.description
        if spec.type is float and spec.min is not None:
            assert d.floating_point_range[0].from_value == spec.min


def test_publishes_joint_states(rig):
    driver, h = rig
    got = []
    h.probe.create_subscription(JointState, 'joint_states', got.append, messages.SUBSCRIPTION_QOS)
    assert h.spin_until(lambda: len(got) >= 3)
    msg = got[-1]
    assert list(msg.name) == ['pitch', 'yaw'] and len(msg.position) == len(msg.velocity) == 2
    assert msg.header.stamp.sec > 0


def test_joint_states_carry_the_applied_voltages_as_effort(rig):
    driver, h = rig
    got = []
    h.probe.create_subscription(JointState, 'joint_states', got.append, messages.SUBSCRIPTION_QOS)
    # One command, then spinning: a long watchdog, so a stall of a loaded machine (CI) cannot
    # zero it before the joint state that carries it is seen.
    driver.set_parameters([Parameter('slew_rate', value=1e5),
                           Parameter('command_timeout', value=10.0)])
    driver._on_voltage_command(Float64MultiArray(data=[9.0, -0.5]))   # clamped to 2.5 V
    assert h.spin_until(lambda: got and tuple(got[-1].effort) == (2.5, -0.5))
    assert driver.core.target == (9.0, -0.5), 'the command as asked; effort as applied'
    response = driver._on_estop(SetBool.Request(data=True), SetBool.Response())
    assert response.success
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))    # refused in ESTOP
    count = len(got)
    assert h.spin_until(lambda: len(got) > count + 2 and tuple(got[-1].effort) == (0.0, 0.0))
    assert driver.backend.u == (0.0, 0.0)


def test_malformed_commands_are_dropped_and_counted(rig):
    driver = rig[0]
    driver.set_parameters([Parameter('slew_rate', value=1e5)])
    for data in ([1.0], [1.0, 2.0, 3.0], [math.nan, 0.0], [0.0, math.inf], []):
        driver._on_voltage_command(Float64MultiArray(data=data))
    assert driver.core.counters['dropped_commands'] == 5
    assert driver.backend.u == (0.0, 0.0)
    time.sleep(0.01)
    driver._on_voltage_command(Float64MultiArray(data=[1.0, -0.5]))
    driver._on_tick()               # a command reaches the rig at the next tick
    assert driver.backend.u == (1.0, -0.5)
    time.sleep(0.01)
    driver._on_voltage_command(Float64MultiArray(data=[9.0, -9.0]))
    driver._on_tick()
    assert driver.backend.u == (2.5, -2.5)
    assert driver.core.counters['commands'] == 2 and driver.core.counters['clamped_commands'] == 1


def test_malformed_command_on_the_topic_is_dropped(rig):
    driver, h = rig
    driver.set_parameters([Parameter('command_timeout', value=10.0)])  # one command, no stream
    pub = h.probe.create_publisher(Float64MultiArray, 'voltage_command', 10)
    assert h.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(Float64MultiArray(data=[1.0, 2.0, 3.0]))
    assert h.spin_until(lambda: driver.core.counters['dropped_commands'] >= 1)
    pub.publish(Float64MultiArray(data=[0.5, 0.25]))
    assert h.spin_until(lambda: driver.core.target == (0.5, 0.25))
    assert h.spin_until(lambda: driver.backend.u == (0.5, 0.25))


def test_bad_parameters_are_rejected_with_a_reason(rig):
    driver = rig[0]
    cases = [Parameter('wind.mean_speed', value=-1.0), Parameter('wind.mean_speed', value='x'),
             Parameter('rate_hz', value=1000.0), Parameter('gust.length', value=0.0),
             Parameter('sensing.counts_per_rev', value=3)]
    for param in cases:
        result = driver.set_parameters([param])[0]
        assert not result.successful and result.reason, param.name
    assert driver.get_parameter('wind.mean_speed').value == 3.8


def test_live_wind_and_sensing_changes_reach_the_backend(rig):
    driver = rig[0]
    results = driver.set_parameters([Parameter('wind.mean_speed', value=2.0),
                                     Parameter('sensing.counts_per_rev', value=1024),
                                     Parameter('max_catch_up', value=0.02)])
    assert all(r.successful for r in results)
    assert driver.backend.wind.params.mean_speed == 2.0
    assert driver.backend.sensor.params.counts_per_rev == 1024
    assert driver.backend.pacer.max_catch_up == 0.02


def test_disturbance_services(rig):
    driver, h = rig
    gust = h.call(Trigger, 'trms_driver/gust', Trigger.Request())
    assert not gust.success and 'wind is off' in gust.message
    on = h.call(SetBool, 'trms_driver/enable_wind', SetBool.Request(data=True))
    assert on.success and driver.backend.wind_enabled
    again = driver._on_enable_wind(SetBool.Request(data=True), SetBool.Response())
    assert again.success and 'already' in again.message
    gust = h.call(Trigger, 'trms_driver/gust', Trigger.Request())
    assert gust.success, gust.message
    jerk = h.call(Trigger, 'trms_driver/jerk', Trigger.Request())
    assert jerk.success and len(driver.backend.jerks) == 1


def test_services_refuse_when_the_backend_is_closed(rig):
    driver = rig[0]
    driver.backend.close()
    for handler, request, response in (
            (driver._on_enable_wind, SetBool.Request(data=True), SetBool.Response()),
            (driver._on_jerk, Trigger.Request(), Trigger.Response())):
        answer = handler(request, response)
        assert not answer.success and 'closed' in answer.message


def test_a_late_tick_is_caught_up_and_a_stall_capped(harness):
    # Ticks by hand only: the tick arithmetic, not the loop thread, is under test.
    driver = harness.add(TrmsDriver(run_loop=False, context=harness.context,
                                    namespace=harness.namespace))
    t0 = driver.backend.time
    driver.core.loop._last = time.monotonic() - 0.05
    driver._on_tick()
    assert driver.backend.time - t0 == pytest.approx(0.05, abs=0.003)
    assert driver.core.counters['late_ticks'] >= 1
    driver.core.loop._last = time.monotonic() - 3.0
    driver._on_tick()
    assert driver.backend.pacer.stalls == 1
    assert driver.backend.time - t0 < 0.05 + 0.1 + 0.01


def test_the_loop_takes_voltage_commands_itself_not_the_executor(harness):
    # Ticks by hand, and the executor never spins the driver after the command is sent.
    driver = harness.add(TrmsDriver(run_loop=False, context=harness.context,
                                    namespace=harness.namespace))
    pub = harness.probe.create_publisher(Float64MultiArray, 'voltage_command', 10)
    assert harness.spin_until(lambda: pub.get_subscription_count() >= 1)
    assert driver.core.counters['commands'] == 0
    for volts in ([0.5, 0.1], [0.7, -0.2], [0.9, -0.3]):
        pub.publish(Float64MultiArray(data=volts))
    deadline = time.monotonic() + 5.0
    while driver.core.counters['commands'] < 3 and time.monotonic() < deadline:
        driver._on_tick()
        time.sleep(0.01)
    # All three handled in order, the newest is the target: nothing lost or reordered.
    assert driver.core.counters['commands'] == 3
    assert driver.core.target == (0.9, -0.3)
    assert driver.core.counters['superseded_commands'] >= 1
    # The subscriber is the hidden helper node, under the driver's namespace.
    names = dict(driver.get_node_names_and_namespaces())
    assert names.get('_trms_driver_polled') == driver.get_namespace()


def test_commands_queued_while_the_loop_stalled_are_stale_not_fresh(harness):
    # A stall longer than command_timeout: what came before it must not drive the motors.
    driver = harness.add(TrmsDriver(run_loop=False, context=harness.context,
                                    namespace=harness.namespace))
    pub = harness.probe.create_publisher(Float64MultiArray, 'voltage_command', 10)
    assert harness.spin_until(lambda: pub.get_subscription_count() >= 1)
    pub.publish(Float64MultiArray(data=[1.0, 1.0]))
    time.sleep(driver.core.watchdog.timeout + 0.1)      # the loop "stalled" this long
    driver._on_tick()
    assert driver.core.counters['stale_commands'] == 1
    assert driver.core.counters['commands'] == 0 and driver.backend.u == (0.0, 0.0)
    # A fresh one is taken as before, its deadline from its own arrival.
    pub.publish(Float64MultiArray(data=[0.5, 0.5]))
    deadline = time.monotonic() + 5.0
    while driver.core.counters['commands'] < 1 and time.monotonic() < deadline:
        driver._on_tick()
        time.sleep(0.005)
    assert driver.core.target == (0.5, 0.5)
    assert driver.core.watchdog.last_feed <= time.monotonic()


def test_command_timeout_zeroes_the_motors_once_and_recovers(rig):
    driver = rig[0]
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    driver.core.watchdog.last_feed = time.monotonic() - 1.0
    for _ in range(3):
        driver._on_tick()
    assert driver.backend.u == (0.0, 0.0)
    assert driver.core.counters['watchdog_trips'] == 1
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    driver._on_tick()
    assert driver.backend.u != (0.0, 0.0) and driver.core.counters['watchdog_trips'] == 1


def test_estop_latches_and_only_reset_releases(rig):
    driver, h = rig
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    on = h.call(SetBool, 'trms_driver/estop', SetBool.Request(data=True))
    assert on.success and driver.core.safety.state.value == 'ESTOP'
    off = h.call(SetBool, 'trms_driver/estop', SetBool.Request(data=False))
    assert not off.success and 'only ~/reset' in off.message
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    assert driver.backend.u == (0.0, 0.0) and driver.core.counters['rejected_commands'] == 1
    reset = h.call(Trigger, 'trms_driver/reset', Trigger.Request())
    assert reset.success and driver.core.safety.state.value == 'ACTIVE'
    assert driver.backend.u == (0.0, 0.0)


def test_diagnostics_report_state_rate_and_counters(rig):
    driver, h = rig
    got = []
    h.probe.create_subscription(messages.DiagnosticArray, 'diagnostics', got.append, 10)
    assert h.spin_until(lambda: got, 3.0)
    values = {kv.key: kv.value for kv in got[-1].status[0].values}
    for key in ('state', 'loop_rate_hz', 'late_ticks', 'dropped_commands', 'rejected_commands',
                'watchdog_trips', 'max_tick_interval_ms'):
        assert key in values, key
    assert values['state'] == 'ACTIVE' and float(values['loop_rate_hz']) > 100.0


def test_destroy_node_writes_zero_volts(ros_context, ros_env):
    driver = TrmsDriver(context=ros_context, namespace=ros_env.namespace)
    driver.backend.write(2.0, -2.0)
    backend = driver.backend
    driver.destroy_node()
    assert backend.u == (0.0, 0.0) and not backend.is_open


def test_an_exception_in_a_tick_faults_and_stops_the_backend_without_a_crash(ros_env):
    made = []

    def broken_driver():
        node = TrmsDriver(namespace=ros_env.namespace)
        node.backend.write(2.0, 2.0)

        def explode(elapsed):
            raise RuntimeError('backend fault')
        node.backend.advance = explode
        made.append(node)
        node.create_timer(0.3, lambda: node.context.try_shutdown())
        return node

    spin_node(broken_driver, args=[])
    driver = made[0]
    assert driver.backend.u == (0.0, 0.0) and not driver.backend.is_open
    safety = driver.core.safety
    assert safety.state.value == 'FAULT' and 'backend fault' in safety.fault_reason
    assert driver.core.counters['callback_errors'] >= 1


def test_params_file_applies_in_a_namespace(ros_context):
    driver = TrmsDriver(context=ros_context, namespace='/rig2',
                        cli_args=['--ros-args', '--params-file', str(CONFIG),
                                  '-p', 'wind.mean_speed:=2.5'])
    try:
        assert driver.get_fully_qualified_name() == '/rig2/trms_driver'
        assert driver.params['wind.mean_speed'] == 2.5
        assert driver.params['rate_hz'] == 500.0
    finally:
        driver.destroy_node()


def test_a_bad_params_file_value_fails_at_start(ros_context, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text("/**/trms_driver:\n  ros__parameters:\n    backend: 'lqr_rig'\n")
    with pytest.raises(ParameterError, match='not one of'):
        TrmsDriver(context=ros_context, cli_args=['--ros-args', '--params-file', str(bad)])


class TeardownLog:
    """What happens, in order, while ``ros_params.stop_node`` takes a driver down."""

    def __init__(self, driver, spinner, device_volts):
        self.events = []
        self.device_at_teardown = None
        backend = driver.backend
        stop, destroy = backend.safe_stop, driver.destroy_node
        spin_stop, shutdown = spinner.stop, spinner.executor.shutdown

        def logged_stop():
            stop()
            self.events.append('backend_safe_stop')

        def logged_spin_stop(*args, **kwargs):
            # The rig is seen from its own side at the moment teardown begins.
            self.device_at_teardown = wait_for_zero(device_volts)
            self.events.append('executor_stop')
            return spin_stop(*args, **kwargs)

        def logged_shutdown(*args, **kwargs):
            self.events.append('executor_shutdown')
            return shutdown(*args, **kwargs)

        def logged_destroy():
            self.events.append('destroy_node')
            destroy()
        backend.safe_stop = logged_stop
        spinner.stop = logged_spin_stop
        spinner.executor.shutdown = logged_shutdown
        driver.destroy_node = logged_destroy


def wait_for_zero(device_volts, timeout: float = 0.05):
    """Return the device's volts once they read 0 V, or what they read after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        volts = tuple(device_volts())
        if all(abs(v) < 3e-3 for v in volts) or time.monotonic() > deadline:
            return volts
        time.sleep(1e-3)


@pytest.mark.parametrize('kind', ('sim', 'serial', 'comedi'))
def test_zero_volts_are_written_before_teardown_starts(kind, ros_context, ros_env, tmp_path,
                                                       monkeypatch, request):
    params = [Parameter('backend', value=kind), Parameter('hardware.stale_latency', value=0.05)]
    if kind == 'serial':
        emulator = Emulator(str(tmp_path / 'ttyTRMS')).start()
        request.addfinalizer(emulator.stop)
        params.append(Parameter('serial.port', value=emulator.link))
        seen = {'device': lambda: emulator.outputs}
    elif kind == 'comedi':
        fake = FakeComedi()
        monkeypatch.setitem(sys.modules, 'comedi', fake)
        (tmp_path / 'comedi0').touch()
        params.append(Parameter('comedi.device', value=str(tmp_path / 'comedi0')))
        seen = {'device': lambda: fake.motor_volts}
    driver = TrmsDriver(context=ros_context, namespace=ros_env.namespace,
                        parameter_overrides=params)
    if kind == 'sim':
        seen = {'device': lambda: driver.backend.u}
    device_volts = seen['device']
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(driver)
    spinner = SpinThread(executor).start()
    deadline = time.monotonic() + 5.0
    while min(abs(v) for v in device_volts()) < 0.5 and time.monotonic() < deadline:
        driver._on_voltage_command(Float64MultiArray(data=[1.0, -1.0]))
        time.sleep(0.005)
    driven = tuple(device_volts())
    assert min(abs(v) for v in driven) > 0.5, f'{kind}: the rig was never driven ({driven})'
    log = TeardownLog(driver, spinner, device_volts)
    stop_node(driver, spinner, 'SIGTERM')
    assert log.events[0] == 'backend_safe_stop', log.events
    assert log.events.index('backend_safe_stop') < log.events.index('executor_stop') \
        < log.events.index('executor_shutdown') < log.events.index('destroy_node'), log.events
    assert all(abs(v) < 3e-3 for v in log.device_at_teardown), \
        f'{kind}: motors at {log.device_at_teardown} V when teardown began'
    steps = [event for event, _ in driver.shutdown_trace]
    assert steps[:2] == ['zero_volts', 'executor_stopped'], steps
    assert all(abs(v) < 3e-3 for v in device_volts()) and not driver.backend.is_open
    assert not driver.rig_loop.running


def test_halt_stops_every_later_write(rig):
    driver = rig[0]
    driver.set_parameters([Parameter('slew_rate', value=1e5)])
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    driver._on_tick()
    assert driver.backend.u == (1.0, 1.0)
    driver.halt('test')
    assert driver.backend.u == (0.0, 0.0) and driver.core.halted
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    driver._on_tick()
    time.sleep(0.02)
    assert driver.backend.u == (0.0, 0.0)
    assert not driver.running()


def test_a_process_that_exits_without_destroying_the_driver_still_writes_zero_volts(ros_env):
    code = ('import sys\nimport rclpy\nfrom std_msgs.msg import Float64MultiArray\n'
            'from trms_afc.nodes.trms_driver import TrmsDriver\n'
            f'rclpy.init()\nd = TrmsDriver(namespace={ros_env.namespace!r})\n'
            'd._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))\n'
            'd._on_tick()\nassert d.backend.u != (0.0, 0.0)\nsys.exit(3)\n')
    done = subprocess.run([sys.executable, '-c', code], env=dict(os.environ),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 3, done.stderr
    assert 'halt (process exit): 0 V written' in done.stdout + done.stderr


def test_a_dead_rig_loop_halts_the_driver_at_zero_volts(rig, thread_deaths):
    driver = rig[0]
    driver.set_parameters([Parameter('slew_rate', value=1e5)])
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    driver._on_tick()
    assert driver.backend.u == (1.0, 1.0)

    def dying(now):
        raise SystemExit('tick escaped its guard')
    driver.rig_loop.tick = dying
    deadline = time.monotonic() + 2.0
    while driver.rig_loop.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert driver.core.halted and driver.backend.u == (0.0, 0.0)
    assert [type(err) for err in thread_deaths] == [SystemExit]
    driver._on_voltage_command(Float64MultiArray(data=[1.0, 1.0]))
    assert driver.backend.u == (0.0, 0.0) and not driver.running()


def test_the_subscriptions_are_those_the_interface_table_documents(harness):
    # interfaces.POLLED drives the README's QoS column: it must be what the driver does.
    driver = harness.add(TrmsDriver(run_loop=False, context=harness.context,
                                    namespace=harness.namespace))
    ns = harness.namespace

    def relative(subs):
        return {s.topic_name[len(ns) + 1:]: s.qos_profile.depth for s in subs}
    polled = {topic for node, topic in interfaces.POLLED if node == interfaces.DRIVER}
    assert relative(driver._command_node.subscriptions) == dict.fromkeys(
        polled, interfaces.POLLED_DEPTH)
    spun = relative(driver.subscriptions)
    expected = {t.name for t in interfaces.TOPICS if interfaces.DRIVER in t.subscribers}
    assert set(spun) == expected - polled and set(spun.values()) == {1}
