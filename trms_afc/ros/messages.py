"""
rclpy glue shared by the nodes: QoS profiles and message conversions.

The QoS choices themselves are documented (and chosen per topic) in ``interfaces``; this
module only maps them to ``QoSProfile`` objects and converts messages to and from plain
values, so that every node builds and checks messages the same way.
"""

from typing import Mapping
from typing import Optional
from typing import Sequence

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension

from trms_afc.schema import interfaces

PUBLISHER_QOS = {
    interfaces.STREAM: QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                  reliability=ReliabilityPolicy.BEST_EFFORT,
                                  durability=DurabilityPolicy.VOLATILE),
    interfaces.RELIABLE: QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                    reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.VOLATILE),
}
SUBSCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)


def create_publisher(node, msg_type, name: str):
    """Create the publisher of topic ``name`` with its QoS from ``interfaces.TOPICS``."""
    spec = interfaces.topic(name, node.get_name())
    return node.create_publisher(msg_type, name, PUBLISHER_QOS[spec.qos])


def create_subscription(node, msg_type, name: str, callback):
    """Create a subscription with the package's one subscription QoS."""
    return node.create_subscription(msg_type, name, callback, SUBSCRIPTION_QOS)


def joint_state(stamp, position: Sequence[float], velocity: Sequence[float],
                effort: Sequence[float] = ()) -> JointState:
    """Build a JointState of [pitch, yaw] stamped ``stamp`` (builtin_interfaces/Time)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(interfaces.JOINT_NAMES)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def write_joint_state(msg: JointState, stamp_ns: int, position: Sequence[float],
                      velocity: Sequence[float], effort: Sequence[float]) -> JointState:
    """
    Overwrite a JointState of ``joint_state`` in place with a sample of [pitch, yaw]; return it.

    For a message published every tick: a new JointState (its header, time and arrays) costs
    about 20 us in rclpy, writing into the one built at start a few. ``stamp_ns``: ROS time
    [ns]. The publish serialises the message, so it can be written again right after.
    """
    stamp = msg.header.stamp
    stamp.sec, stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    for values, array in ((position, msg.position), (velocity, msg.velocity),
                          (effort, msg.effort)):
        array[0] = values[0]
        array[1] = values[1]
    return msg


def axes(msg: JointState):
    """Parse a JointState: ({axis: (pos, vel, eff)}, '') or (None, why)."""
    return interfaces.parse_axes(msg.name, msg.position, msg.velocity, msg.effort)


def float_array(values: Sequence[float], labels: Sequence[str] = (),
                rows: int = 1) -> Float64MultiArray:
    """Build a Float64MultiArray; with ``labels`` its layout names rows x labels slots."""
    msg = Float64MultiArray()
    msg.data = [float(v) for v in values]
    if labels:
        cols = len(labels)
        msg.layout.dim = [
            MultiArrayDimension(label='axis:' + ','.join(interfaces.JOINT_NAMES[:rows]),
                                size=rows, stride=rows * cols),
            MultiArrayDimension(label=','.join(labels), size=cols, stride=cols),
        ]
    return msg


def diagnostics(node, stamp, values: Mapping[str, object], message: str = 'ok',
                level: bytes = DiagnosticStatus.OK) -> DiagnosticArray:
    """Build one DiagnosticStatus named after ``node`` with ``values`` as key/values."""
    status = DiagnosticStatus(level=level, name=node.get_fully_qualified_name(),
                              message=message, hardware_id=node.get_name())
    status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


def driver_rig_at_rest(msg: DiagnosticArray) -> Optional[bool]:
    """Return the driver's ``rig_at_rest`` in ``msg`` (None: not the driver's, or absent)."""
    for status in msg.status:
        if status.hardware_id == interfaces.DRIVER:
            for kv in status.values:
                if kv.key == 'rig_at_rest':
                    return kv.value != 'False'
    return None
