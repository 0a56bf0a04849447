"""
Our own Python per tick in the nodes, without rclpy's executor and DDS around it.

In one process, with nothing spinning: the driver's tick (``TrmsDriver._on_tick``: read the
simulated rig, the safety rules, the write, the stamped JointState built and published) and
the controller's two callbacks (``AfcController._on_joint_state`` on a freshly stamped
message, then ``_on_tick``: the watchdog, the phase lock, both axes' AFC step, the command
published), each timed over many calls after a warm-up. Beside the CPU each node takes in
the ROS loop benchmark, this says how much of it is ours and how much is rclpy's.
``python -m benchmarks.node_cost`` prints the result as JSON (the ROS part runs it so, in a
process of its own).
"""

import json
import sys
import time
from typing import Dict

from benchmarks.stats import percentiles


def _timed(call, n: int):
    clock = time.perf_counter_ns
    samples = []
    for _ in range(n):
        t0 = clock()
        call()
        samples.append(clock() - t0)
    return percentiles(samples, 1e-3)


def run(calls: int = 5000, warmup: int = 500) -> Dict[str, object]:
    """Time the callbacks ``calls`` times each after ``warmup`` calls; microseconds."""
    import rclpy
    from trms_afc.nodes.afc_controller import AfcController
    from trms_afc.nodes.trms_driver import TrmsDriver
    from trms_afc.ros import messages
    rclpy.init()
    driver = controller = None
    try:
        driver = TrmsDriver(run_loop=False)
        period = 1.0 / driver.params['rate_hz']
        clock = [time.monotonic()]

        def driver_tick():
            clock[0] += period
            driver._on_tick(clock[0])

        controller = AfcController()
        stamp = controller.get_clock().now().to_msg()
        controller._on_reference(messages.joint_state(stamp, (0.1, 0.3), (0.0, 0.0)))
        controller.driver_state = 'active'
        state = messages.joint_state(stamp, (0.05, 0.2), (0.0, 0.0), (1.0, -0.5))

        def joint_state():
            state.header.stamp = controller.get_clock().now().to_msg()
            controller._on_joint_state(state)

        for _ in range(warmup):
            driver_tick()
            joint_state()
            controller._on_tick()
        out = {'unit': 'us per call', 'calls': calls,
               'driver_tick': _timed(driver_tick, calls),
               'controller_joint_state': _timed(joint_state, calls),
               'controller_tick': _timed(controller._on_tick, calls),
               'controller_commands': controller.counters['commands']}
        return out
    finally:
        if driver is not None:
            driver.halt('benchmark done')
            driver.destroy_node()
        if controller is not None:
            controller.destroy_node()
        rclpy.try_shutdown()


def main(argv=None) -> int:
    """Entry point: ``python -m benchmarks.node_cost [calls]``; prints JSON."""
    args = sys.argv[1:] if argv is None else argv
    calls = int(args[0]) if args else 5000
    print(json.dumps(run(calls, min(500, calls))))
    return 0


if __name__ == '__main__':
    sys.exit(main())
