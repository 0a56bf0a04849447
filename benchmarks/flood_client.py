"""
A hostile or careless client in its own process, for ``benchmarks.robustness``.

``python -m benchmarks.flood_client MODE NAMESPACE SECONDS SEED [RATE]`` sends as fast as
one Python process can (or RATE a second) for SECONDS once it is ready, then prints
``SENT n FROM t0 TO t1`` (monotonic times of the flood). Modes:

* ``commands``: ``voltage_command`` with normal values, NaN, inf, 1e308, denormals, wrong
  lengths and, every 1000th, an array of 10^6 entries (reliable, depth 10, like
  ``ros2 topic pub``);
* ``services``: the driver's ``~/enable_wind``, ``~/gust``, ``~/jerk``, ``~/estop`` and
  ``~/reset`` interleaved, without waiting for answers (at most 64 outstanding);
* ``parameters``: ``set_parameters`` on the driver with random names (declared ones and
  rclpy's standard ones) and values of random types;
* ``joint_states_stale`` / ``joint_states_fresh``: ``joint_states`` for the controller,
  stamped 10 s in the past or now, with random (also non-finite) angles;
* ``reference``: ``reference`` for the controller with random (also non-finite) values.
"""

import math
import random
import sys
import time

from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger

from trms_afc.ros import messages
from trms_afc.schema import interfaces
from trms_afc.schema import driver_parameters

RELIABLE = messages.PUBLISHER_QOS[interfaces.RELIABLE]
ODD = (math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 2.2250738585072014e-308)


def _value(rng: random.Random):
    kind = rng.randrange(5)
    if kind == 0:
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=rng.random() < 0.5)
    if kind == 1:
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                              integer_value=rng.randint(-2 ** 63, 2 ** 63 - 1))
    if kind == 2:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                              double_value=rng.choice(ODD + (rng.uniform(-1e3, 1e3),)))
    if kind == 3:
        return ParameterValue(type=ParameterType.PARAMETER_STRING,
                              string_value=rng.choice(('', 'fast', 'sim', 'afc', 'x' * 300)))
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                          double_array_value=[rng.random() for _ in range(rng.randrange(4))])


def _joint_state(node: Node, rng: random.Random, age: float) -> JointState:
    msg = JointState(name=list(interfaces.JOINT_NAMES))
    msg.position = [rng.choice(ODD) if rng.random() < 0.1 else rng.uniform(-1, 1)
                    for _ in range(2)]
    msg.velocity = [rng.uniform(-1, 1) for _ in range(2)]
    stamp = node.get_clock().now().nanoseconds - int(age * 1e9)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    return msg


def wait_for_answers(node, pending: list, most: int, end: float) -> None:
    """Spin until at most ``most`` calls are unanswered (or the time is up)."""
    while len(pending) > most and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
        pending[:] = [f for f in pending if not f.done()]


def main(argv) -> int:
    """Flood for the given seconds; print how many were sent."""
    mode, namespace, seconds, seed = argv[1], argv[2], float(argv[3]), int(argv[4])
    rate = float(argv[5]) if len(argv) > 5 else 0.0     # [1/s], 0: as fast as it can
    rng = random.Random(seed)
    window = {'start': None, 'end': None}   # set once the client is ready
    rclpy.init()
    node = Node('flood_client', namespace=namespace)
    sent = 0
    pub = None      # the publisher of the publishing modes (the others call services)
    try:
        if mode == 'commands':
            pub = node.create_publisher(Float64MultiArray, 'voltage_command', RELIABLE)
            big = Float64MultiArray(data=[1.0] * 1_000_000)
            samples = [Float64MultiArray(data=d) for d in (
                [1.0, 0.5], [math.nan, 0.0], [math.inf, 1.0], [1e308, -1e308], [1.0], [],
                [1.0, 2.0, 3.0], [5e-324, -5e-324], [-2.4, 2.4])]
            send = (lambda: pub.publish(big if sent % 1000 == 999
                                        else samples[sent % len(samples)]))
        elif mode == 'services':
            clients = [(node.create_client(SetBool, f'{interfaces.DRIVER}/{name}'), SetBool)
                       for name in ('enable_wind', 'estop')]
            clients += [(node.create_client(Trigger, f'{interfaces.DRIVER}/{name}'), Trigger)
                        for name in ('gust', 'jerk', 'reset')]
            for client, _ in clients:
                client.wait_for_service(timeout_sec=10.0)
            pending = []

            def send():
                client, kind = rng.choice(clients)
                request = kind.Request()
                if kind is SetBool:
                    request.data = rng.random() < 0.5
                pending.append(client.call_async(request))
                wait_for_answers(node, pending, 64, window['end'])
        elif mode == 'parameters':
            client = node.create_client(SetParameters, f'{interfaces.DRIVER}/set_parameters')
            client.wait_for_service(timeout_sec=10.0)
            names = [s.name for s in driver_parameters.DRIVER_PARAMS] + [
                'use_sim_time', 'start_type_description_service', 'not_a_parameter']
            pending = []

            def send():
                params = [ParameterMsg(name=rng.choice(names), value=_value(rng))
                          for _ in range(rng.randint(1, 3))]
                pending.append(client.call_async(SetParameters.Request(parameters=params)))
                wait_for_answers(node, pending, 16, window['end'])
        elif mode in ('joint_states_stale', 'joint_states_fresh'):
            pub = node.create_publisher(JointState, 'joint_states', RELIABLE)
            age = 10.0 if mode.endswith('stale') else 0.0
            send = (lambda: pub.publish(_joint_state(node, rng, age)))
        elif mode == 'reference':
            pub = node.create_publisher(JointState, 'reference', RELIABLE)
            send = (lambda: pub.publish(_joint_state(node, rng, 0.0)))
        else:
            raise SystemExit(f'unknown mode {mode!r}')
        ready_by = time.monotonic() + 10.0
        while (pub is not None and pub.get_subscription_count() == 0
               and time.monotonic() < ready_by):
            rclpy.spin_once(node, timeout_sec=0.05)   # flood only once someone listens
        window['start'] = time.monotonic()
        window['end'] = window['start'] + seconds
        while time.monotonic() < window['end']:
            if rate:
                wait = window['start'] + sent / rate - time.monotonic()
                if wait > 0.0:
                    time.sleep(wait)
            send()
            sent += 1
        window['end'] = time.monotonic()
    finally:
        # CLOCK_MONOTONIC, the same in every process of this machine.
        print(f'SENT {sent} FROM {window["start"]} TO {window["end"]}', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
