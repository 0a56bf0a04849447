"""
rclpy glue shared by the nodes: QoS profiles and message conversions.

The QoS choices themselves are documented (and chosen per topic) in ``interfaces``; this
module only maps them to ``QoSProfile`` objects and converts messages to and from plain
values, so that every node builds and checks messages the same way.
"""

from dataclasses import dataclass
import math
import time
from typing import Callable
from typing import Dict
from typing import Mapping
from typing import Optional
from typing import Sequence
from typing import Tuple

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from rclpy.node import Node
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


def create_publisher(node, role: str, msg_type, name: str):
    """
    Create ``node``'s publisher of ``name`` with its QoS from ``interfaces.TOPICS``.

    ``role`` is the node's entry there (``interfaces.DRIVER``...), not its name, which a
    ``__node:=`` remap changes.
    """
    spec = interfaces.topic(name, role)
    return node.create_publisher(msg_type, name, PUBLISHER_QOS[spec.qos])


def create_subscription(node, msg_type, name: str, callback):
    """Create a subscription with the package's one subscription QoS."""
    return node.create_subscription(msg_type, name, callback, SUBSCRIPTION_QOS)


# A polled subscription holds what arrived between two polls, so that each is handled (and
# counted) as a callback would have been; best effort and volatile as SUBSCRIPTION_QOS.
POLLED_DEPTH = interfaces.POLLED_DEPTH
POLLED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=POLLED_DEPTH,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)


def polled_subscription(owner, msg_type, name: str, callback):
    """
    Subscribe ``owner``'s ``name`` (its remaps applied) on a helper node no executor spins.

    Return (helper node, subscription). The owner takes its messages with ``take_queued``
    and hands them to ``callback``; the executor never wakes for them. The helper is named after
    the owner with a leading underscore and ``_polled``, which hides it from node lists.
    """
    helper = Node(f'_{owner.get_name()}_polled', context=owner.context,
                  namespace=owner.get_namespace(), use_global_arguments=False,
                  start_parameter_services=False, enable_rosout=False)
    return helper, helper.create_subscription(msg_type, owner.resolve_topic_name(name),
                                              callback, POLLED_QOS)


def take_queued(subscription, on_message: Callable[[object, float], None]) -> int:
    """
    Hand each message queued on ``subscription`` to ``on_message(msg, arrival)``; count them.

    Oldest first, at most ``POLLED_DEPTH`` a call; nothing is allocated when none is queued.
    ``arrival`` [s, ``time.monotonic``] is when the middleware received it (its system-clock
    reception time carried over to the steady clock; now when the middleware gives none).
    """
    taken = 0
    while taken < POLLED_DEPTH:
        with subscription.handle:
            got = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        if got is None:
            break
        received_ns = got[1].get('received_timestamp') or 0
        age = (time.time_ns() - received_ns) * 1e-9 if received_ns > 0 else 0.0
        on_message(got[0], time.monotonic() - max(0.0, age))
        taken += 1
    return taken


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


def diagnostics(node, role: str, stamp, values: Mapping[str, object], message: str = 'ok',
                level: bytes = DiagnosticStatus.OK) -> DiagnosticArray:
    """
    Build one DiagnosticStatus of ``node`` with ``values`` as key/values.

    Its name is the node's full name; its ``hardware_id`` is the node's ``role``
    (``interfaces.DRIVER``...), by which the other nodes find the driver's report
    (``driver_report``) whatever the node was renamed to.
    """
    status = DiagnosticStatus(level=level, name=node.get_fully_qualified_name(),
                              message=message, hardware_id=role)
    status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


def status_values(msg: DiagnosticArray, hardware_id: str) -> Optional[Dict[str, str]]:
    """Return the key/values of ``hardware_id``'s status in ``msg`` (None: it has none)."""
    for status in msg.status:
        if status.hardware_id == hardware_id:
            return {kv.key: kv.value for kv in status.values}
    return None


@dataclass(frozen=True)
class DriverReport:
    """What the driver's ``diagnostics`` say that other nodes follow (None: not said)."""

    state: Optional[str] = None         # rules.DriverState value: ACTIVE, ESTOP, FAULT
    u_limit: Optional[float] = None     # [V] its voltage limit
    rig_at_rest: Optional[bool] = None  # False while a real rig waits for the beam at rest
    malformed: Tuple[str, ...] = ()     # keys whose value could not be read (ignored)


def driver_report(msg: DiagnosticArray) -> Optional[DriverReport]:
    """Return the driver's report in ``msg`` (None: the message is not the driver's)."""
    values = status_values(msg, interfaces.DRIVER)
    if values is None:
        return None
    u_limit = values.get('u_limit')
    malformed = ()
    if u_limit is not None:
        try:
            u_limit = float(u_limit)
        except ValueError:
            u_limit = None
        if u_limit is None or not (math.isfinite(u_limit) and u_limit > 0.0):
            u_limit, malformed = None, ('u_limit',)
    rig_at_rest = values.get('rig_at_rest')
    return DriverReport(state=values.get('state'), u_limit=u_limit,
                        rig_at_rest=None if rig_at_rest is None else rig_at_rest != 'False',
                        malformed=malformed)
