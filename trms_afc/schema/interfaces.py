"""
The ROS interface of the package as plain data: topics, services, message layouts, QoS.

Pure (no rclpy): the nodes build their publishers, subscriptions and services from these
tables, ``parameters.render_markdown_table`` documents them, and the checks of incoming data
(``parse_axes``, ``parse_voltage_command``) live here so every node validates the same way.

All names are relative (``joint_states``) or private (``~/gust``), so a whole rig can be moved
with ``--ros-args -r __ns:=/rig2``. The tables name each node by its role (``DRIVER``...),
which a ``-r __node:=`` rename leaves as it is.

QoS. Two publisher profiles are used:

* ``stream``: BEST_EFFORT, VOLATILE, KEEP_LAST depth 1, for the high-rate loop signals
  (``joint_states``, ``voltage_command``, ``~/state``). On a control loop the newest sample
  is the only useful one: a late retransmission is worse than a lost sample.
* ``reliable``: RELIABLE, VOLATILE, KEEP_LAST depth 10, for the low-rate signals
  (``reference``, ``wind_speed``, ``disturbance``, ``diagnostics``) that tools may log.

Every subscription in the package is BEST_EFFORT, VOLATILE, KEEP_LAST depth 1, which is
compatible with both publisher profiles (a best-effort reader matches any writer), so nodes
can be recombined or replaced by a reliable publisher (e.g. a ``ros2 topic pub``) freely.
The exception, ``POLLED``: the driver's rig loop takes ``voltage_command`` itself at each
tick, not through the executor, so that subscription holds ``POLLED_DEPTH`` messages (what
arrives between two ticks, each handled and counted as a callback would be).
Third-party readers of the ``stream`` topics must be best effort (``ros2 topic echo``
adapts to the publisher by itself).
"""

from dataclasses import dataclass
import math
from typing import Dict
from typing import Optional
from typing import Sequence
from typing import Tuple

JOINT_NAMES = ('pitch', 'yaw')

DRIVER = 'trms_driver'
CONTROLLER = 'afc_controller'
REFERENCE = 'reference_generator'
MONITOR = 'trms_monitor'
NODE_NAMES = (DRIVER, CONTROLLER, REFERENCE)

STREAM = 'stream'
RELIABLE = 'reliable'
QOS_DESCRIPTIONS = {
    STREAM: 'best effort, depth 1',
    RELIABLE: 'reliable, depth 10',
}
SUBSCRIPTION_QOS_DESCRIPTION = 'best effort, depth 1'
POLLED_DEPTH = 10
POLLED = {(DRIVER, 'voltage_command')}    # (node, topic) subscriptions its own loop takes


def subscription_qos_description(node: str, topic: str) -> str:
    """Describe the QoS of ``node``'s subscription to ``topic``."""
    if (node, topic) in POLLED:
        return f'best effort, depth {POLLED_DEPTH}, taken by the rig loop at each tick'
    return SUBSCRIPTION_QOS_DESCRIPTION


# ~/state (std_msgs/Float64MultiArray): STATE_SLOTS values for pitch, then the same for yaw.
STATE_SLOTS = 6
AFC_STATE_LABELS = ('s', 'eps_hat', 'theta_norm', 'u_a', 'u_r', 'u_p')
PID_STATE_LABELS = ('e', 'de', 'unused', 'u_i', 'u_d', 'u_p')
STATE_LAYOUT_DOC = (
    'per axis (pitch then yaw, 12 values): AFC [s, eps_hat, |Theta| V, u_a V, u_r V, u_p V]; '
    'PID [e rad, de rad/s, 0, u_i V, u_d V, u_p V]')
REFERENCE_DOC = ('sensor_msgs/JointState, names [pitch, yaw]: position = desired angle [rad], '
                 'velocity = its rate [rad/s], effort = its acceleration [rad/s^2]')


@dataclass(frozen=True)
class TopicSpec:
    """One topic: who publishes it, who reads it, its type, QoS and meaning."""

    name: str
    msg_type: str
    publisher: str
    subscribers: Tuple[str, ...]
    qos: str
    description: str


@dataclass(frozen=True)
class ServiceSpec:
    """One service, named relative to its node (``~/`` = the node's private namespace)."""

    name: str
    srv_type: str
    node: str
    description: str


TOPICS = (
    TopicSpec('joint_states', 'sensor_msgs/msg/JointState', DRIVER, (CONTROLLER, MONITOR),
              STREAM, 'sensed angles [rad] and estimated rates [rad/s] of [pitch, yaw], '
              'at rate_hz; effort = the voltages applied to [main, tail] in that tick, '
              'after every safety rule [V]'),
    TopicSpec('voltage_command', 'std_msgs/msg/Float64MultiArray', CONTROLLER,
              (DRIVER, MONITOR), STREAM,
              'data = [u_main, u_tail] [V]; wrong length or non-finite is dropped and counted; '
              'applied clamped, slew-limited and cut at the soft stops, 0 V after '
              'command_timeout or outside ACTIVE'),
    TopicSpec('estop', 'std_msgs/msg/Bool', 'hardware button bridge', (DRIVER,), RELIABLE,
              'true latches the emergency stop (0 V until ~/reset); false releases nothing'),
    TopicSpec('reference', 'sensor_msgs/msg/JointState', REFERENCE, (CONTROLLER, MONITOR),
              RELIABLE, REFERENCE_DOC),
    TopicSpec('~/state', 'std_msgs/msg/Float64MultiArray', CONTROLLER, (), STREAM,
              'controller internals, ' + STATE_LAYOUT_DOC),
    TopicSpec('wind_speed', 'std_msgs/msg/Float64', DRIVER, (MONITOR,), RELIABLE,
              'wind speed at the rig [m/s], at disturbance_rate_hz'),
    TopicSpec('disturbance', 'std_msgs/msg/Float64MultiArray', DRIVER, (MONITOR,), RELIABLE,
              'data = [w_pitch, w_yaw] [N m], wind + jerk torques, at disturbance_rate_hz'),
    TopicSpec('diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', DRIVER,
              (CONTROLLER, MONITOR), RELIABLE,
              'state ACTIVE / ESTOP / FAULT and its reason, loop rate, late ticks, dropped and '
              'rejected commands, watchdog trips; 1 Hz and at every state change'),
    TopicSpec('diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', CONTROLLER, (MONITOR,),
              RELIABLE,
              'counters (dropped joint states / references, stale ticks, ...), 1 Hz'),
)

SERVICES = (
    ServiceSpec('~/estop', 'std_srvs/srv/SetBool', DRIVER,
                'true latches the emergency stop (0 V); false is refused: only ~/reset '
                'releases'),
    ServiceSpec('~/reset', 'std_srvs/srv/Trigger', DRIVER,
                'leave ESTOP / FAULT; refused with the reason while the cause persists'),
    ServiceSpec('~/enable_wind', 'std_srvs/srv/SetBool', DRIVER,
                'switch the fan on (ramping in over wind.ramp_time) or off'),
    ServiceSpec('~/gust', 'std_srvs/srv/Trigger', DRIVER,
                'start a 1-cosine gust (gust.speed, gust.length) now; fails if the wind is off'),
    ServiceSpec('~/jerk', 'std_srvs/srv/Trigger', DRIVER,
                'apply a half-sine torque pulse (jerk.*) now'),
    ServiceSpec('~/reset', 'std_srvs/srv/Trigger', CONTROLLER,
                'zero the adaptive states (Theta, eps_hat) or the PID integrals'),
    ServiceSpec('~/restart', 'std_srvs/srv/Trigger', REFERENCE,
                'restart the reference clock at t = 0 (the prefilter state is kept)'),
)


def topic(name: str, publisher: str) -> TopicSpec:
    """Return the spec of topic ``name`` as published by node ``publisher``."""
    for spec in TOPICS:
        if spec.name == name and spec.publisher == publisher:
            return spec
    raise KeyError(f'no topic {name!r} published by {publisher!r} in interfaces.TOPICS')


def _finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def parse_axes(names: Sequence[str], position: Sequence[float], velocity: Sequence[float] = (),
               effort: Sequence[float] = ()
               ) -> Tuple[Optional[Dict[str, Tuple[float, float, float]]], str]:
    """
    Check a JointState's fields; return ({axis: (position, velocity, effort)}, '').

    ``names`` must hold 'pitch' and 'yaw' once each (any order, other joints ignored);
    ``position`` must have one entry per name; ``velocity`` and ``effort`` may be empty (read
    as 0) or have one entry per name. The values used must be finite. On failure returns
    (None, reason).
    """
    names = list(names)
    n = len(names)
    for axis in JOINT_NAMES:
        if names.count(axis) != 1:
            return None, f'names {names} must contain {axis!r} exactly once'
    if len(position) != n:
        return None, f'{len(position)} positions for {n} names'
    for label, values in (('velocity', velocity), ('effort', effort)):
        if len(values) not in (0, n):
            return None, f'{len(values)} {label} entries for {n} names (expected 0 or {n})'
    out = {}
    for axis in JOINT_NAMES:
        i = names.index(axis)
        triple = (position[i], velocity[i] if len(velocity) else 0.0,
                  effort[i] if len(effort) else 0.0)
        if not _finite(triple):
            return None, f'non-finite value for {axis}: {triple}'
        out[axis] = tuple(float(v) for v in triple)
    return out, ''


def parse_voltage_command(data: Sequence[float]) -> Tuple[Optional[Tuple[float, float]], str]:
    """Check ``voltage_command`` data; return ((u_main, u_tail) [V], '') or (None, reason)."""
    if len(data) != 2:
        return None, f'expected 2 values [u_main, u_tail], got {len(data)}'
    if not _finite(data):
        return None, f'non-finite voltage in {list(data)}'
    return (float(data[0]), float(data[1])), ''


def state_values(kind: str, terms) -> Tuple[float, ...]:
    """Return the 12 values of ``~/state`` from a controller's (pitch, yaw) step terms."""
    out = []
    for t in terms:
        if kind == 'afc':
            out += [t.s, t.eps_hat, t.theta_norm, t.u_a, t.u_r, t.u_p]
        else:
            out += [t.e, t.de, 0.0, t.u_i, t.u_d, t.u_p]
    return tuple(float(v) for v in out)


def state_labels(kind: str) -> Tuple[str, ...]:
    """Return the slot labels of ``~/state`` for controller ``kind``."""
    return AFC_STATE_LABELS if kind == 'afc' else PID_STATE_LABELS
