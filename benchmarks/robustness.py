"""
Floods and storms from other processes against running nodes: the loop must keep its rate.

``python -m benchmarks.robustness [--seconds 10] [--out benchmarks/robustness.json]``
starts ``trms_driver`` (sim backend, 500 Hz, no controller) as a process and, one after
the other, lets ``benchmarks.flood_client`` processes flood it: ``voltage_command`` as fast
as one Python process can publish (including NaN, inf, denormals, wrong lengths and arrays
of 10^6 entries), a storm of service calls, a storm of parameter sets of random types, and
a ``use_sim_time`` set. A probe in this process counts ``joint_states`` (the loop's rate)
during and after each flood, and checks every applied voltage (their effort) and every
driver state reported on ``diagnostics``. Then ``afc_controller`` runs alone against floods
of stale and of fresh ``joint_states`` with a flood of ``reference``: it must publish
nothing on stale states, only finite commands within its limit on fresh ones, and stop
within ``state_timeout`` when they end. Prints a Markdown table (docs/safety.md has the
last run's).
"""

import argparse
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from trms_afc.ros import messages
from trms_afc.schema import interfaces
from trms_afc.schema import common
from trms_afc.schema import driver_parameters

RATE_HZ = 500.0
AFTER_S = 5.0
DRIVER_STATES = {'ACTIVE', 'ESTOP', 'FAULT'}
FLOODS = ('commands', 'services', 'parameters')
# The table: commands at 2 000, 10 000 and 30 000 a second, then each flood as fast as
# one client can.
DEFAULT_FLOODS_TEXT = ('commands@2000', 'commands@10000', 'commands@30000', 'commands', 'services',
                       'parameters')


class Probe:
    """Counts joint states and commands, checks applied voltages and driver states."""

    def __init__(self, context, namespace: str):
        self.node = Node('robustness_probe', namespace=namespace, context=context)
        deep = QoSProfile(depth=1000, reliability=messages.SUBSCRIPTION_QOS.reliability)
        # joint_states by arrival here, and by their stamps (the driver's own tick times,
        # turned into this machine's monotonic time): a probe that lags behind a flood
        # still sees the driver's rate in the stamps.
        self.joint_times, self.stamp_times, self.command_times = [], [], []
        self._wall_minus_monotonic = time.time() - time.monotonic()
        self.bad_effort = self.bad_commands = 0
        self.states = set()
        self.node.create_subscription(JointState, 'joint_states', self._on_joint, deep)
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics,
                                      deep)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.limit = common.find(driver_parameters.DRIVER_PARAMS, 'u_limit').default

    def watch_commands(self) -> None:
        """Count ``voltage_command`` too (not during the driver's floods: it would be one)."""
        deep = QoSProfile(depth=1000, reliability=messages.SUBSCRIPTION_QOS.reliability)
        self.node.create_subscription(Float64MultiArray, 'voltage_command', self._on_command,
                                      deep)

    def _on_joint(self, msg) -> None:
        self.joint_times.append(time.monotonic())
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.stamp_times.append(stamp - self._wall_minus_monotonic)
        if len(msg.effort) != 2 or not all(math.isfinite(v) and abs(v) <= self.limit
                                           for v in msg.effort):
            self.bad_effort += 1

    def _on_command(self, msg) -> None:
        self.command_times.append(time.monotonic())
        if len(msg.data) != 2 or not all(math.isfinite(v) and abs(v) <= self.limit
                                         for v in msg.data):
            self.bad_commands += 1

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            for kv in status.values:
                if status.hardware_id == interfaces.DRIVER and kv.key == 'state':
                    self.states.add(kv.value)

    def spin(self, seconds: float) -> None:
        """Run callbacks for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def rate(self, times, start: float, end: float) -> float:
        """Return the messages per second in [start, end)."""
        return sum(start <= t < end for t in times) / (end - start)


def start_node(module: str, namespace: str, env: dict, log: Path, *params):
    """Start ``trms_afc.nodes.<module>`` as a process, its output to ``log``."""
    args = [sys.executable, '-m', f'trms_afc.nodes.{module}', '--ros-args', '-r',
            f'__ns:={namespace}']
    for p in params:
        args += ['-p', p]
    # A file, not a pipe: a full pipe would block the node's logging, and so the node.
    with open(log, 'w') as out:
        return subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT)


def flood(mode: str, namespace: str, seconds: float, env: dict, seed: int, rate: float = 0.0):
    """Start a flood client (``rate`` a second, 0: as fast as it can); return the process."""
    return subprocess.Popen([sys.executable, '-m', 'benchmarks.flood_client', mode, namespace,
                             str(seconds), str(seed), str(rate)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def parse_flood(text: str):
    """Return (mode, rate) of ``commands`` or ``commands@2000`` (rate 0: as fast as it can)."""
    mode, _, rate = text.partition('@')
    if mode not in FLOODS:
        raise argparse.ArgumentTypeError(f'{mode!r} is not one of {", ".join(FLOODS)}')
    try:
        value = float(rate) if rate else 0.0
    except ValueError:
        raise argparse.ArgumentTypeError(f'rate {rate!r} of {text!r} is not a number')
    if not (value >= 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f'rate of {text!r} must be >= 0')
    return mode, value


DEFAULT_FLOODS = [parse_flood(text) for text in DEFAULT_FLOODS_TEXT]


def sent(process):
    """Wait for a flood client; return (how many it sent, flood start, flood end)."""
    out, _ = process.communicate(timeout=120)
    line = next((x for x in out.splitlines() if x.startswith('SENT ')), None)
    if line is None or 'None' in line:
        raise RuntimeError(f'the flood client did not flood: {out}')
    words = line.split()
    return int(words[1]), float(words[3]), float(words[5])


def stop(process, log: Path) -> str:
    """SIGINT a node; return its output."""
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    return log.read_text()


def run_driver(probe: Probe, namespace: str, env: dict, seconds: float, floods) -> list:
    """Flood the driver; return the table rows."""
    rows = []
    probe.spin(3.0)
    start = time.monotonic()
    probe.spin(seconds)
    rows.append({'what': 'nothing (baseline)', 'sent': 0,
                 'during_hz': probe.rate(probe.stamp_times, start, time.monotonic()),
                 'received_hz': probe.rate(probe.joint_times, start, time.monotonic())})
    for mode, rate in floods:
        client = flood(mode, namespace, seconds, env, FLOODS.index(mode), rate)
        while client.poll() is None:
            probe.spin(0.1)
        count, start, end = sent(client)
        probe.spin(AFTER_S)
        rows.append({'what': f'{mode} at {rate:g}/s' if rate else mode, 'sent': count,
                     'sent_per_s': count / seconds,
                     'during_hz': probe.rate(probe.stamp_times, start, end),
                     'received_hz': probe.rate(probe.joint_times, start, end),
                     'after_hz': probe.rate(probe.stamp_times, end + 1.0, time.monotonic())})
    # use_sim_time, the trap of the issue: must be refused, the loop must not stop.
    client = probe.node.create_client(SetParameters, f'{interfaces.DRIVER}/set_parameters')
    client.wait_for_service(timeout_sec=10.0)
    value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=True)
    future = client.call_async(SetParameters.Request(
        parameters=[ParameterMsg(name='use_sim_time', value=value)]))
    while not future.done():
        probe.spin(0.05)
    result = future.result().results[0]
    start = time.monotonic()
    probe.spin(seconds)
    rows.append({'what': 'use_sim_time = true', 'sent': 1,
                 'refused': not result.successful, 'reason': result.reason,
                 'after_hz': probe.rate(probe.stamp_times, start, time.monotonic())})
    return rows


def run_controller(probe: Probe, namespace: str, env: dict, seconds: float) -> list:
    """Flood the controller alone; return the table rows."""
    rows = []
    for i, mode in enumerate(('joint_states_stale', 'joint_states_fresh')):
        clients = [flood(mode, namespace, seconds, env, 10 + i),
                   flood('reference', namespace, seconds, env, 20 + i)]
        while any(c.poll() is None for c in clients):
            probe.spin(0.05)
        windows = [sent(c) for c in clients]
        counts = [w[0] for w in windows]
        _, start, end = windows[0]     # the joint-state flood's own window
        probe.spin(2.0)
        during = [t for t in probe.command_times if start <= t < end]
        after = [t for t in probe.command_times if t >= end]
        rows.append({'what': f'controller: {mode} + reference', 'sent': sum(counts),
                     'sent_per_s': sum(counts) / seconds,
                     'commands_during_hz': len(during) / (end - start),
                     'last_command_after_end_s': (max(after) - end) if after else None})
    rows.append({'what': 'controller: commands that were not finite or beyond the limit',
                 'count': probe.bad_commands})
    return rows


def main(argv=None) -> int:
    """Run both parts; print the table and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seconds', type=float, default=10.0, help='each flood (default 10)')
    parser.add_argument('--out', type=Path, help='write the figures as JSON here')
    parser.add_argument('--floods', nargs='+', type=parse_flood, default=DEFAULT_FLOODS,
                        help='the driver floods to run, MODE or MODE@RATE (default: '
                             f'{" ".join(DEFAULT_FLOODS_TEXT)})')
    parser.add_argument('--driver-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='a parameter of the flooded driver, e.g. loop_priority:=0')
    parser.add_argument('--no-controller', action='store_true',
                        help='skip the floods of the controller')
    args = parser.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix='trms_robustness_')
    env = dict(os.environ, ROS_DOMAIN_ID=str(150 + os.getpid() % 60),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_HOME=tmp, ROS_LOG_DIR=tmp)
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                                           'ROS_HOME', 'ROS_LOG_DIR')})
    namespace = f'/robust{os.getpid()}'
    context = Context()
    rclpy.init(context=context)
    probe = Probe(context, namespace)
    results = {'rate_hz': RATE_HZ, 'seconds': args.seconds, 'load_start': os.getloadavg()}
    driver_log = Path(tmp) / 'trms_driver.log'
    driver = start_node('trms_driver', namespace, env, driver_log, f'rate_hz:={RATE_HZ}',
                        *args.driver_param)
    results['driver_params'] = args.driver_param
    try:
        results['driver'] = run_driver(probe, namespace, env, args.seconds, args.floods)
    finally:
        log = stop(driver, driver_log)
    results['driver_alive_to_the_end'] = driver.returncode == 0
    results['driver_states_seen'] = sorted(probe.states)
    results['bad_applied_voltages'] = probe.bad_effort
    errors = [line for line in log.splitlines() if 'callback_errors' in line]
    results['driver_final_counters'] = errors[-1].split('counters ', 1)[-1] if errors else ''
    results['controller'], results['controller_alive_to_the_end'] = [], True
    if not args.no_controller:
        controller_log = Path(tmp) / 'afc_controller.log'
        controller = start_node('afc_controller', namespace, env, controller_log,
                                f'rate_hz:={RATE_HZ}')
        try:
            probe.watch_commands()
            probe.spin(3.0)
            results['controller'] = run_controller(probe, namespace, env, args.seconds)
        finally:
            stop(controller, controller_log)
        results['controller_alive_to_the_end'] = controller.returncode == 0
    results['load_end'] = os.getloadavg()
    probe.node.destroy_node()
    rclpy.try_shutdown(context=context)
    print(table(results))
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + '\n')
    # (bad_effort only counts in the driver's part: the controller's floods are fake joint
    # states without effort)
    ok = (results['driver_alive_to_the_end'] and results['controller_alive_to_the_end']
          and not results['bad_applied_voltages'] and not probe.bad_commands
          and results['driver_states_seen'] and set(results['driver_states_seen'])
          <= DRIVER_STATES)
    return 0 if ok else 1


def _f(value, fmt='{:.0f}') -> str:
    return '' if value is None else fmt.format(value)


def table(r: dict) -> str:
    """Format the figures as Markdown."""
    lines = [f'driver at {r["rate_hz"]:g} Hz, floods of {r["seconds"]:g} s, load average '
             f'{r["load_start"][0]:.2f} at start, {r["load_end"][0]:.2f} at end', '',
             '| what was sent (from another process) | sent | joint_states during (by stamp) '
             '| received here during | after (by stamp) |', '|---|---|---|---|---|']
    for row in r['driver']:
        what = row['what']
        if 'refused' in row:
            what += f' ({"refused: " + row["reason"] if row["refused"] else "ACCEPTED"})'
        rate = f'{row["sent"]} ({row["sent_per_s"]:.0f}/s)' if 'sent_per_s' in row else (
            str(row['sent']) if row['sent'] else '')
        lines.append(f'| {what} | {rate} | {_f(row.get("during_hz"))} Hz | '
                     f'{_f(row.get("received_hz"))} Hz | {_f(row.get("after_hz"))} Hz |')
    lines += ['', f'driver: alive to the end {r["driver_alive_to_the_end"]}, controller: '
                  f'{r["controller_alive_to_the_end"]}; driver states seen '
                  f'{r["driver_states_seen"]}, applied voltages beyond the limit or not finite '
                  f'{r["bad_applied_voltages"]}; final counters {r["driver_final_counters"]}',
              '', '| controller, flooded | sent | commands during | last command after the '
                  'flood ended |', '|---|---|---|---|']
    for row in r['controller']:
        if 'count' in row:
            lines.append(f'| {row["what"]} | {row["count"]} | | |')
            continue
        last = row['last_command_after_end_s']
        lines.append(f'| {row["what"]} | {row["sent"]} ({row["sent_per_s"]:.0f}/s) | '
                     f'{row["commands_during_hz"]:.0f} Hz | '
                     f'{"none" if last is None else f"{last * 1e3:.0f} ms"} |')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
