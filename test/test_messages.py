"""The message conversions shared by the nodes (``trms_afc.ros.messages``)."""

import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import pytest
import rclpy
from std_msgs.msg import Float64MultiArray

from trms_afc.ros import messages
from trms_afc.schema import interfaces


def test_write_joint_state_overwrites_the_message_in_place():
    msg = messages.joint_state(Time(), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    arrays = (msg.position, msg.velocity, msg.effort)
    out = messages.write_joint_state(msg, 12_345_678_901, (0.1, -0.2), (0.3, 0.4), (2.5, -1.0))
    assert out is msg
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345_678_901)
    assert list(msg.name) == list(interfaces.JOINT_NAMES)
    assert (list(msg.position), list(msg.velocity), list(msg.effort)) == (
        [0.1, -0.2], [0.3, 0.4], [2.5, -1.0])
    # The next sample replaces every value; the arrays are the same objects (no allocation).
    messages.write_joint_state(msg, 7, (1.0, 2.0), (3.0, 4.0), (0.0, 0.5))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 7)
    assert list(msg.position) == [1.0, 2.0] and list(msg.effort) == [0.0, 0.5]
    assert all(a is b for a, b in zip(arrays, (msg.position, msg.velocity, msg.effort)))
    parsed, why = messages.axes(msg)
    assert why == '' and parsed['yaw'] == (2.0, 4.0, 0.5)


def status(node, **values):
    return DiagnosticStatus(hardware_id=node, values=[KeyValue(key=k, value=v)
                                                      for k, v in values.items()])


def test_the_driver_s_report_is_read_from_its_own_status_only():
    read = messages.driver_report
    assert read(DiagnosticArray(status=[status('afc_controller', rig_at_rest='False')])) is None
    report = read(DiagnosticArray(status=[status('trms_driver', state='ACTIVE')]))
    assert report == messages.DriverReport(state='ACTIVE')
    assert read(DiagnosticArray(
        status=[status('trms_driver', rig_at_rest='False')])).rig_at_rest is False
    report = read(DiagnosticArray(status=[status('afc_controller', rig_at_rest='False'),
                                          status('trms_driver', rig_at_rest='True',
                                                 u_limit='2.5')]))
    assert report.rig_at_rest is True and report.u_limit == 2.5 and report.malformed == ()


@pytest.mark.parametrize('bad', ['', 'volts', 'inf', 'nan', '0', '-2.5'])
def test_a_driver_limit_that_is_not_a_positive_voltage_is_reported_malformed(bad):
    report = messages.driver_report(DiagnosticArray(
        status=[status('trms_driver', state='FAULT', u_limit=bad)]))
    assert report.u_limit is None and report.malformed == ('u_limit',)
    assert report.state == 'FAULT'


def test_a_polled_subscription_follows_its_owner_s_remaps_and_hands_over_in_order(harness):
    owner = harness.add(rclpy.create_node(
        'owner', context=harness.context, namespace=harness.namespace,
        cli_args=['--ros-args', '-r', 'owner:cmd:=cmd_remapped']))
    got = []
    helper, sub = messages.polled_subscription(owner, Float64MultiArray, 'cmd', got.append)
    assert helper.get_name() == '_owner_polled'
    assert helper.get_namespace() == owner.get_namespace()
    assert sub.topic_name == f'{owner.get_namespace()}/cmd_remapped'   # the owner's remap
    pub = owner.create_publisher(Float64MultiArray, sub.topic_name, 10)
    deadline = time.monotonic() + 5.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    for k in range(messages.POLLED_DEPTH + 3):
        pub.publish(Float64MultiArray(data=[float(k)]))
    time.sleep(0.2)
    assert not got                                  # no callback ran by itself
    taken = []
    count = messages.take_queued(sub, lambda msg, arrival: taken.append((msg, arrival)))
    now = time.monotonic()
    # At most one queue's worth per call, oldest first; KEEP_LAST kept the newest.
    assert count == len(taken) == messages.POLLED_DEPTH and not got
    values = [m.data[0] for m, _ in taken]
    assert values == sorted(values) and values[-1] == messages.POLLED_DEPTH + 2
    # Each with when the middleware received it: the 0.2 s slept ago, not now.
    ages = [now - arrival for _, arrival in taken]
    assert all(0.15 < age < 5.0 for age in ages)
    assert messages.take_queued(sub, lambda msg, arrival: taken.append(msg)) == 0
    helper.destroy_node()
