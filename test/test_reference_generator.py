"""In-process tests of the reference_generator node (its own context and domain per test)."""

import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from trms_afc.schema import reference_parameters
from trms_afc.ros import messages
from trms_afc.nodes.reference_generator import ReferenceGenerator
from trms_afc.simulation.closed_loop import PITCH_RANGE
from trms_afc.simulation.closed_loop import YAW_RANGE


@pytest.fixture
def generator(harness):
    """Return the generator under test, the references received, the harness."""
    node = harness.add(ReferenceGenerator(context=harness.context,
                                          namespace=harness.namespace))
    got = []
    harness.probe.create_subscription(JointState, 'reference', got.append,
                                      messages.SUBSCRIPTION_QOS)
    return node, got, harness


def test_parameters_declared_with_defaults(generator):
    node = generator[0]
    for spec in reference_parameters.REFERENCE_PARAMS:
        assert node.get_parameter(spec.name).value == spec.default


def test_publishes_position_rate_and_acceleration(generator):
    node, got, h = generator
    assert h.spin_until(lambda: len(got) >= 3)
    msg = got[-1]
    assert list(msg.name) == ['pitch', 'yaw']
    assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 2
    axes, reason = messages.axes(msg)
    assert axes is not None, reason


def test_reference_limits_are_the_beam_ranges(generator):
    node = generator[0]
    assert node.axes['pitch'].filter.limits == PITCH_RANGE
    assert node.axes['yaw'].filter.limits == YAW_RANGE
    node.axes['pitch'].filter.reset(0.0)
    node.set_parameters([Parameter('pitch.kind', value='constant'),
                         Parameter('pitch.offset', value=1.0)])
    for _ in range(4000):
        r = node.axes['pitch'].sample(100.0, 0.01)
    assert r[0] <= PITCH_RANGE[1] + 1e-9


def test_shape_changes_are_live_and_smooth(generator):
    node, got, h = generator
    before = node.axes['yaw'].filter.state
    results = node.set_parameters([Parameter('yaw.kind', value='square'),
                                   Parameter('yaw.amplitude', value=0.3),
                                   Parameter('prefilter_bandwidth', value=4.0)])
    assert all(r.successful for r in results)
    assert node.axes['yaw'].spec.kind == 'square' and node.axes['yaw'].spec.amplitude == 0.3
    assert node.axes['pitch'].filter.bandwidth == 4.0
    assert node.axes['yaw'].filter.state == before


def test_bad_parameters_rejected_with_a_reason(generator):
    node = generator[0]
    for param in (Parameter('pitch.kind', value='sawtooth'), Parameter('yaw.period', value=0.0),
                  Parameter('pitch.offset', value=2.0), Parameter('rate_hz', value=50.0),
                  Parameter('prefilter_bandwidth', value='fast')):
        result = node.set_parameters([param])[0]
        assert not result.successful and result.reason, param.name
    assert node.axes['pitch'].spec == reference_parameters.DEFAULT_REFERENCES['pitch']


def test_restart_resets_the_reference_clock(generator):
    node, _, h = generator
    h.spin_until(lambda: node.time > 0.3, 2.0)
    before = node.sample(time.monotonic())
    answer = h.call(Trigger, 'reference_generator/restart', Trigger.Request())
    assert answer.success and node.time < 0.3
    after = node.sample(time.monotonic())
    # The default yaw sine starts again from 0, blended in: no jump in what is published.
    for (r0, dr0, _), (r1, dr1, _) in zip(before, after):
        assert abs(r1 - r0) < 0.02 and abs(dr1 - dr0) < 0.2


def test_the_clock_is_held_at_0_while_the_driver_waits_for_the_beam_at_rest(generator):
    node, got, h = generator
    h.spin_until(lambda: node.time > 0.3, 2.0)

    def driver_says(at_rest: str) -> None:
        node._on_diagnostics(DiagnosticArray(status=[DiagnosticStatus(
            hardware_id='trms_driver', values=[KeyValue(key='rig_at_rest', value=at_rest)])]))
    driver_says('False')
    count = len(got)
    h.spin_until(lambda: len(got) > count + 20, 2.0)
    assert len(got) > count + 20 and node.time < 0.05   # published, at t = 0 all along
    driver_says('True')
    h.spin_until(lambda: node.time > 0.2, 2.0)
    assert node.time > 0.2


def test_hold_until_restart_starts_the_clock_at_the_first_restart(harness):
    node = harness.add(ReferenceGenerator(
        context=harness.context, namespace=harness.namespace,
        parameter_overrides=[Parameter('hold_until_restart', value=True)]))
    start = time.monotonic()
    harness.spin_until(lambda: time.monotonic() - start > 0.3, 1.0)
    assert node.time < 0.05
    answer = harness.call(Trigger, 'reference_generator/restart', Trigger.Request())
    assert answer.success
    harness.spin_until(lambda: node.time > 0.2, 2.0)
    assert node.time > 0.2


def test_published_positions_never_leave_the_rig_range(generator):
    node = generator[0]
    for axis, (lo, hi) in (('pitch', PITCH_RANGE), ('yaw', YAW_RANGE)):
        node.axes[axis].filter.state = (hi + 5.0, 50.0, 0.0)   # a corrupted filter state
    samples = node.sample(node._last_tick + 0.01)
    for (r, _, _), (lo, hi) in zip(samples, (PITCH_RANGE, YAW_RANGE)):
        assert lo <= r <= hi
    node.axes['pitch'].filter.state = (float('nan'), 0.0, 0.0)
    assert node.sample(node._last_tick + 0.01)[0][0] == 0.0
