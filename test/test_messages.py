"""The message conversions shared by the nodes (``trms_afc.ros.messages``)."""

from builtin_interfaces.msg import Time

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
