"""In-process tests of the afc_controller node (its own context and domain per test)."""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import pytest
import rclpy.duration
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger

from trms_afc.schema import interfaces
from trms_afc.schema import controller_parameters
from trms_afc.ros import messages
from trms_afc.nodes.afc_controller import AfcController
from trms_afc.nodes.reference_generator import ReferenceGenerator
from trms_afc.nodes.trms_driver import TrmsDriver


def joint_state(pitch, yaw, names=('pitch', 'yaw'), velocity=(), effort=()):
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(pitch), float(yaw)]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


@pytest.fixture
def loop(harness):
    """Return the controller under test, captured commands and states, the harness."""
    controller = harness.add(AfcController(context=harness.context,
                                           namespace=harness.namespace))
    commands, states = [], []
    harness.probe.create_subscription(Float64MultiArray, 'voltage_command', commands.append,
                                      messages.SUBSCRIPTION_QOS)
    harness.probe.create_subscription(Float64MultiArray, 'afc_controller/state', states.append,
                                      messages.SUBSCRIPTION_QOS)
    return controller, commands, states, harness


def test_every_gain_is_a_parameter(loop):
    controller = loop[0]
    for spec in controller_parameters.CONTROLLER_PARAMS:
        assert controller.get_parameter(spec.name).value == spec.default


def test_silent_until_it_has_a_joint_state_and_a_reference(loop):
    controller, commands, _, h = loop
    h.spin_until(lambda: controller.counters['ticks'] > 20, 2.0)
    controller._on_joint_state(joint_state(0.0, 0.0))
    h.spin_until(lambda: controller.counters['ticks'] > 40, 2.0)
    assert controller.counters['steps'] == 0 and commands == []


def test_closes_the_loop_and_publishes_command_and_state(loop):
    controller, commands, states, h = loop
    controller._on_joint_state(joint_state(0.0, 0.0))
    controller._on_reference(joint_state(0.2, -0.1, velocity=(0.0, 0.0), effort=(0.0, 0.0)))
    assert h.spin_until(lambda: commands and states)
    assert len(commands[-1].data) == 2
    assert all(abs(u) <= 2.5 for u in commands[-1].data)
    state = states[-1]
    assert len(state.data) == 2 * interfaces.STATE_SLOTS
    assert state.layout.dim[1].label == ','.join(interfaces.AFC_STATE_LABELS)


def test_malformed_joint_states_and_references_are_dropped_and_counted(loop):
    controller = loop[0]
    bad = [joint_state(0.0, 0.0, names=('pitch', 'roll')),
           joint_state(0.0, math.nan),
           joint_state(0.0, 0.0, velocity=(1.0,)),
           joint_state(0.0, 0.0, names=('pitch', 'pitch'))]
    short = JointState(name=['pitch', 'yaw'], position=[0.0])
    for msg in bad + [short]:
        controller._on_joint_state(msg)
        controller._on_reference(msg)
    assert controller.counters['dropped_joint_states'] == 5
    assert controller.counters['dropped_references'] == 5
    assert controller.measurement is None and controller.reference is None
    controller._on_joint_state(joint_state(0.1, 0.2, names=('yaw', 'pitch')))
    assert controller.measurement['pitch'][0] == pytest.approx(0.2)


def test_stale_joint_states_stop_commanding_and_freeze_until_they_return(loop):
    controller, commands, _, h = loop
    controller._on_joint_state(joint_state(0.0, 0.0))
    controller._on_reference(joint_state(0.3, 0.3))
    assert h.spin_until(lambda: controller.counters['steps'] > 2 and commands)
    controller.state_watchdog.last_feed = time.monotonic() - 10.0
    assert h.spin_until(lambda: controller.counters['stale_ticks'] > 2)
    steps, published = controller.counters['steps'], len(commands)
    h.spin_until(lambda: controller.counters['stale_ticks'] > 20, 1.0)
    assert controller.counters['steps'] == steps and controller.counters['stale_episodes'] == 1
    h.spin_until(lambda: False, 0.05)
    assert len(commands) <= published + 1   # at most one already in flight
    controller._on_joint_state(joint_state(0.0, 0.0))
    assert h.spin_until(lambda: controller.counters['steps'] > steps + 2)
    assert all(a.adapting for a in controller.controller.axes)


def test_reordered_and_old_joint_states_are_dropped(loop):
    controller = loop[0]
    now = controller.get_clock().now()
    newer, older = joint_state(0.1, 0.0), joint_state(0.2, 0.0)
    newer.header.stamp = now.to_msg()
    older.header.stamp = (now - rclpy.duration.Duration(seconds=0.01)).to_msg()
    controller._on_joint_state(newer)
    controller._on_joint_state(older)
    assert controller.counters['reordered_joint_states'] == 1
    assert controller.measurement['pitch'][0] == pytest.approx(0.1)
    stale = joint_state(0.3, 0.0)
    stale.header.stamp = (now - rclpy.duration.Duration(seconds=5.0)).to_msg()
    controller._on_joint_state(stale)
    assert controller.counters['old_joint_states'] == 1


# ESTOP / FAULT; or a real rig holding 0 V after its zeroing until the beam has rested:
# nothing to learn from while the motors do not get the commands.
@pytest.mark.parametrize('key, frozen, active', [('state', 'FAULT', 'ACTIVE'),
                                                 ('rig_at_rest', 'False', 'True')])
def test_a_driver_in_estop_or_fault_or_not_at_rest_freezes_adaptation(loop, key, frozen,
                                                                      active):
    controller, commands, _, h = loop
    diag = DiagnosticArray(status=[DiagnosticStatus(
        hardware_id='trms_driver', values=[KeyValue(key=key, value=frozen)])])
    controller._on_diagnostics(diag)
    controller._on_joint_state(joint_state(0.0, 0.0))
    controller._on_reference(joint_state(0.3, 0.3))
    assert h.spin_until(lambda: controller.counters['steps'] > 2)
    assert not any(a.adapting for a in controller.controller.axes)
    diag.status[0].values[0].value = active
    controller._on_diagnostics(diag)
    steps = controller.counters['steps']
    assert h.spin_until(lambda: controller.counters['steps'] > steps + 2)
    assert all(a.adapting for a in controller.controller.axes)


def test_an_exception_in_a_callback_is_counted_not_raised(loop):
    controller = loop[0]
    controller._on_joint_state(joint_state(0.0, 0.0))
    controller._on_reference(joint_state(0.3, 0.3))

    def explode(*args):
        raise RuntimeError('core bug')
    controller.controller.step = explode
    controller.guard.wrap(controller._on_tick)()
    assert controller.counters['callback_errors'] == 1


def test_gain_changes_are_live_and_bad_ones_rejected(loop):
    controller = loop[0]
    ok = controller.set_parameters([Parameter('afc.pitch.lam', value=4.0),
                                    Parameter('afc.yaw.beta', value=0.3)])
    assert all(r.successful for r in ok)
    assert controller.controller.axes[0].gains.lam == 4.0
    assert controller.controller.axes[1].gains.beta == 0.3
    for param in (Parameter('afc.pitch.chi', value=0.0), Parameter('afc.pitch.lam', value=2),
                  Parameter('controller', value='lqr'), Parameter('rate_hz', value=100.0),
                  Parameter('pid.yaw.kp', value=-1.0)):
        result = controller.set_parameters([param])[0]
        assert not result.successful and result.reason, param.name
    assert controller.controller.axes[0].gains.chi == controller.params['afc.pitch.chi']


def test_switching_controller_builds_the_other_one(loop):
    controller, commands, states, h = loop
    assert controller.set_parameters([Parameter('controller', value='pid')])[0].successful
    assert controller.controller.kind == 'pid'
    controller.set_parameters([Parameter('pid.pitch.kp', value=3.0)])
    assert controller.controller.axes[0].gains.kp == 3.0
    controller._on_joint_state(joint_state(0.0, 0.0))
    controller._on_reference(joint_state(0.1, 0.0))
    assert h.spin_until(lambda: states)
    assert states[-1].layout.dim[1].label == ','.join(interfaces.PID_STATE_LABELS)


def test_reset_zeroes_the_adaptive_states(loop):
    controller, _, _, h = loop
    axis = controller.controller.axes[0]
    axis.theta[:] = 1.0
    axis.eps_hat = 0.5
    answer = h.call(Trigger, 'afc_controller/reset', Trigger.Request())
    assert answer.success
    assert not axis.theta.any() and axis.eps_hat == 0.0


def test_the_controller_saturates_at_the_driver_s_voltage_limit(loop):
    controller = loop[0]
    driver_limit = 1.5
    status = DiagnosticStatus(hardware_id='trms_driver', values=[
        KeyValue(key='state', value='ACTIVE'), KeyValue(key='u_limit', value=str(driver_limit))])
    controller._on_diagnostics(DiagnosticArray(status=[status]))
    assert controller.u_limit == driver_limit
    assert all(axis.u_limit == driver_limit for axis in controller.controller.axes)


@pytest.mark.parametrize('bad', ['abc', 'nan', '-1', '0'])
def test_a_malformed_driver_limit_is_ignored_and_counted(loop, bad):
    controller = loop[0]
    before = controller.u_limit
    status = DiagnosticStatus(hardware_id='trms_driver', values=[
        KeyValue(key='state', value='ESTOP'), KeyValue(key='u_limit', value=bad)])
    controller._on_diagnostics(DiagnosticArray(status=[status]))
    assert controller.u_limit == before
    assert all(axis.u_limit == before for axis in controller.controller.axes)
    assert controller.counters['malformed_diagnostics'] == 1
    assert controller.counters['callback_errors'] == 0
    assert controller.driver_state == 'ESTOP'     # the rest of the report still counts


def feed(h, rate_hz):
    """Publish joint states and a reference from the probe at ``rate_hz``."""
    joints = h.probe.create_publisher(JointState, 'joint_states', 10)
    reference = h.probe.create_publisher(JointState, 'reference', 10)

    def publish():
        msg = joint_state(0.0, 0.0)
        msg.header.stamp = h.probe.get_clock().now().to_msg()
        joints.publish(msg)
        reference.publish(joint_state(0.1, 0.0))
    h.probe.create_timer(1.0 / rate_hz, publish)


def test_state_is_decimated_to_its_rate_while_every_step_commands(loop):
    controller, commands, states, h = loop
    assert controller.set_parameters([Parameter('state_rate_hz', value=20.0)])[0].successful
    feed(h, 200.0)
    assert h.spin_until(lambda: controller.counters['steps'] > 2)
    start = time.monotonic()
    first = dict(controller.counters)
    assert h.spin_until(lambda: time.monotonic() - start > 1.0 and
                        controller.counters['states'] - first['states'] >= 10, 4.0)
    steps = controller.counters['steps'] - first['steps']
    sent = controller.counters['states'] - first['states']
    elapsed = time.monotonic() - start
    assert controller.counters['commands'] == controller.counters['steps']
    # 20 Hz, one more for the window's edges; the steps run at up to 500 Hz.
    assert 10 <= sent <= 20.0 * elapsed + 1.5
    assert steps > 4 * sent


def test_arrival_mode_steps_once_per_joint_state(loop):
    controller, commands, _, h = loop
    assert controller.set_parameters([Parameter('tick_mode', value='arrival')])[0].successful
    controller._on_reference(joint_state(0.1, 0.0))
    controller._on_joint_state(joint_state(0.0, 0.0))
    steps = controller.counters['steps']
    assert steps == 1
    h.spin_until(lambda: False, 0.2)   # the timer only supervises now
    assert controller.counters['steps'] == steps
    for k in range(25):
        controller._on_joint_state(joint_state(0.001 * k, 0.0))
    assert controller.counters['steps'] == steps + 25
    assert controller.set_parameters([Parameter('tick_mode', value='timer')])[0].successful
    assert h.spin_until(lambda: controller.counters['steps'] > steps + 30)


def test_arrival_mode_still_notices_joint_states_that_stop(loop):
    controller, _, _, h = loop
    assert controller.set_parameters([Parameter('tick_mode', value='arrival')])[0].successful
    controller._on_reference(joint_state(0.1, 0.0))
    controller._on_joint_state(joint_state(0.0, 0.0))
    assert h.spin_until(lambda: controller.counters['stale_episodes'] == 1, 2.0)


def test_a_phase_lead_beyond_half_a_period_is_rejected_with_the_reason(harness):
    controller = harness.add(AfcController(
        context=harness.context, namespace=harness.namespace,
        parameter_overrides=[Parameter('rate_hz', value=1000.0)]))
    result = controller.set_parameters([Parameter('phase_lead', value=1e-3)])[0]
    assert not result.successful and 'half a control period' in result.reason
    for name, bad in (('tick_mode', 'sometimes'), ('phase_gain', 1.5), ('state_rate_hz', 0.0)):
        result = controller.set_parameters([Parameter(name, value=bad)])[0]
        assert not result.successful and result.reason, name
    assert controller.set_parameters([Parameter('phase_gain', value=0.0)])[0].successful
    assert controller.phase.gain == 0.0


def test_renamed_nodes_still_find_each_other(harness):
    # A node's role in interfaces.TOPICS, and the driver's report on diagnostics, go by the
    # role, not the node's name, which `-r __node:=` changes (it used to raise at start).
    def renamed(name):
        return {'context': harness.context, 'namespace': harness.namespace,
                'cli_args': ['--ros-args', '-r', f'__node:={name}']}
    driver = harness.add(TrmsDriver(**renamed('rig_a')))
    controller = harness.add(AfcController(**renamed('ctl_a')))
    harness.add(ReferenceGenerator(**renamed('ref_a')))
    reports = []
    harness.probe.create_subscription(DiagnosticArray, 'diagnostics', reports.append,
                                      messages.SUBSCRIPTION_QOS)
    assert harness.spin_until(lambda: controller.counters['steps'] > 50, 10.0)
    assert harness.spin_until(lambda: driver.core.counters['commands'] > 50, 5.0)
    answer = harness.call(SetBool, 'rig_a/estop', SetBool.Request(data=True))
    assert answer.success, answer.message
    assert harness.spin_until(lambda: controller.driver_state == 'ESTOP', 5.0)

    def seen():
        return {(s.name, s.hardware_id) for msg in reports for s in msg.status}
    expected = {(f'{harness.namespace}/rig_a', interfaces.DRIVER),
                (f'{harness.namespace}/ctl_a', interfaces.CONTROLLER)}
    assert harness.spin_until(lambda: expected <= seen(), 5.0), seen()
