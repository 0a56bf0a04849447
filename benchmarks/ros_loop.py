"""
ROS 2 loop timing: the three nodes as separate processes, measured from outside.

For every rate R (driver and controller ``rate_hz``; the reference generator keeps its
100 Hz) and executor (``single``: the nodes' default ``SingleThreadedExecutor``; ``events``:
the ``EventsExecutor`` opt-in, ``TRMS_EXECUTOR=events``, see ``ros_params``), the nodes are
started as ``sys.executable -m trms_afc.<node> --ros-args -r __ns:=NS -p ...``
with their own ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a temporary
ROS_HOME / ROS_LOG_DIR. No node file is changed; a probe node in this process (its own
``SingleThreadedExecutor``, best effort, depth 1000 so it does not drop samples) subscribes to
``joint_states`` and ``voltage_command`` and records, per message, the DDS message info
(source timestamp, received timestamp, publication sequence number).

Method:

* **Driver period**: differences of consecutive ``joint_states`` header stamps (the driver
  stamps each message in its timer callback). A gap in the publication sequence numbers is
  a sample the probe missed, not a driver tick, so such pairs are left out.
  *Period error* = period - 1/R; *within 0.5 ms* = share of periods with
  |error| <= 0.5 ms; *skipped ticks* = sum over periods of round(period * R) - 1.
* **Controller period**: differences of the DDS source timestamps of ``voltage_command``
  (set when the controller publishes; the message has no header).
* **Latency (sensor to command)**: the controller runs on its own timer and uses the newest
  joint state it has. For each command, the joint state it used is taken as the newest one
  that had arrived before the command was published (matching by arrival order; a joint
  state's arrival is its DDS source timestamp plus the median source-to-probe delivery time,
  so that a late delivery to the probe alone cannot mismatch), and the latency is the
  command's DDS received timestamp at the probe (the same host and transport as the driver)
  minus that joint state's header stamp. It therefore contains the driver's time from the
  stamp to the publish, the delivery of the joint state, the age of the sample when the
  controller's timer fires (its timer is phase-locked to the arrivals, ``phase_lead``
  after them: 0.2 ms by default), the controller step, and the delivery of the command.
  Beside it, each leg's delivery to the probe (``joint_state_delivery_ms``,
  ``command_delivery_ms``: median, p99, how many took over 5 ms): commands late with the
  controller's periods on time are a stall of the probe, which the latency then contains.
* **Settings**: a row marked with a parameter runs that node with it, the others at their
  defaults. ``tick_mode arrival``: the controller steps in the joint state's callback, so
  the latency has no lead and no timer in it (the default stays ``timer``, issue 12).
  ``loop_priority 10``: the driver's rig loop thread runs ``SCHED_FIFO`` 10 (an opt-in of
  a rig PC; the default 0 is normal scheduling, docs/safety.md says why). These rows use
  the floor of their rate and executor measured for the row at the defaults.
* **CPU per node**: utime + stime of each node process from /proc/<pid>/stat over the
  measurement window, divided by the window's wall time (100 % = one core).
"""

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict
from typing import List

import numpy as np

from benchmarks.stats import percentiles

NODES = (('trms_driver', 'trms_driver'), ('afc_controller', 'afc_controller'),
         ('reference_generator', 'reference_generator'))
RATES = (200.0, 500.0, 1000.0)
EXECUTORS = ('single', 'events')
# The node settings measured with each executor besides the defaults ({}): the controller
# stepping on each arrival, the driver's loop at SCHED_FIFO (both opt-ins).
SETTINGS = {'single': ({},),
            'events': ({}, {'tick_mode': 'arrival'}, {'loop_priority': 10})}
SETTING_NODE = {'tick_mode': 'afc_controller', 'phase_lead': 'afc_controller',
                'loop_priority': 'trms_driver'}
# Goals of issue 12, at 500 Hz and 1 kHz.
GOAL_RATE = 1000.0        # the rate of the CPU goal
GOAL_WITHIN = 0.999       # share of driver periods within +/-0.5 ms
GOAL_LATENCY_P99_MS = {500.0: 2.0, 1000.0: 1.0}
GOAL_CPU_PERCENT = 20.0   # busiest node at GOAL_RATE [% of a core]
GOAL_VS_FLOOR = 1.5       # ours / bare-rclpy floor, each figure (ros_floor.vs_floor)
WITHIN_S = 0.5e-3


def _cpu_seconds(pid: int) -> float:
    """Return utime + stime of process ``pid`` [s] (0.0 if it is gone)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as f:
            fields = f.read().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return 0.0


def _environment(domain_id: int, home: Path, executor: str) -> Dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_HOME=str(home), ROS_LOG_DIR=str(home / 'log'), PYTHONUNBUFFERED='1')
    for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'TRMS_EXECUTOR'):
        env.pop(name, None)
    env['TRMS_EXECUTOR'] = executor
    return env


def settings_label(settings: Dict[str, object]) -> str:
    """Name node settings as a row shows them: 'tick_mode arrival', ... ('' for none)."""
    return ', '.join(f'{name} {value}' for name, value in settings.items())


def config_label(row: Dict[str, object]) -> str:
    """Name a row's configuration: its executor, and its settings if any."""
    settings = settings_label(row.get('settings', {}))
    return row['executor'] + (f', {settings}' if settings else '')


def _start_nodes(namespace: str, rate: float, env, log_dir: Path,
                 settings: Dict[str, object] = None) -> Dict[str, subprocess.Popen]:
    children = {}
    for name, module in NODES:
        cmd = [sys.executable, '-m', f'trms_afc.nodes.{module}', '--ros-args', '-r',
               f'__ns:={namespace}']
        if name in ('trms_driver', 'afc_controller'):
            cmd += ['-p', f'rate_hz:={rate:.1f}']
        for key, value in (settings or {}).items():
            if SETTING_NODE[key] == name:
                cmd += ['-p', f'{key}:={value}']
        with open(log_dir / f'{name}.log', 'wb') as log:
            children[name] = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL,
                                              stdout=log, stderr=subprocess.STDOUT,
                                              start_new_session=True)
    return children


def _stop_nodes(children: Dict[str, subprocess.Popen], timeout: float = 5.0) -> Dict[str, int]:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [c for c in children.values() if c.poll() is None]
        if not alive:
            break
        for c in alive:
            c.send_signal(sig)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(c.poll() is None for c in alive):
            time.sleep(0.05)
    return {n: c.wait() for n, c in children.items()}


class Probe:
    """Records joint_states and voltage_command with their DDS message info."""

    def __init__(self, context, namespace: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy
        from rclpy.qos import QoSProfile
        from rclpy.qos import ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        self.node = rclpy.create_node('bench_probe', context=context, namespace=namespace)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        self.recording = False
        self.joint_states: List[tuple] = []   # (stamp, source, received, seq)
        self.commands: List[tuple] = []       # (source, received, seq)
        self.seen = {'joint_states': 0, 'voltage_command': 0}
        self.node.create_subscription(JointState, 'joint_states', self._on_joint_state, qos)
        self.node.create_subscription(Float64MultiArray, 'voltage_command', self._on_command,
                                      qos)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def _on_joint_state(self, msg, info) -> None:
        self.seen['joint_states'] += 1
        if self.recording:
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self.joint_states.append((stamp, info['source_timestamp'],
                                      info['received_timestamp'],
                                      info['publication_sequence_number']))

    def _on_command(self, msg, info) -> None:
        self.seen['voltage_command'] += 1
        if self.recording:
            self.commands.append((info['source_timestamp'], info['received_timestamp'],
                                  info['publication_sequence_number']))

    def spin_for(self, seconds: float, until=None) -> None:
        """Process callbacks for ``seconds`` (or until ``until()`` holds)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if until is not None and until():
                return
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        """Destroy the probe node."""
        self.executor.remove_node(self.node)
        self.node.destroy_node()


PROBE_LATE_NS = 5_000_000     # a delivery to the probe this late is its stall, not the loop's


def period_stats(stamps_ns: np.ndarray, seq: np.ndarray, rate: float) -> Dict[str, object]:
    """Period, period error, share within 0.5 ms and skipped ticks of one publisher."""
    if stamps_ns.size < 3:
        return {'samples': int(stamps_ns.size)}
    period = 1.0 / rate
    consecutive = np.diff(seq) == 1 if seq is not None else np.ones(stamps_ns.size - 1, bool)
    periods = np.diff(stamps_ns)[consecutive] * 1e-9
    err = periods - period
    skipped = np.maximum(np.rint(periods / period) - 1, 0)
    span = (stamps_ns[-1] - stamps_ns[0]) * 1e-9
    missed = int(np.count_nonzero(~consecutive))
    return {
        'samples': int(stamps_ns.size),
        'achieved_rate_hz': (seq[-1] - seq[0]) / span if seq is not None and span > 0
        else (stamps_ns.size - 1) / span,
        'period_error_ms': {'p50': float(np.percentile(np.abs(err), 50) * 1e3),
                            'p99': float(np.percentile(np.abs(err), 99) * 1e3),
                            'max': float(np.max(np.abs(err)) * 1e3),
                            'mean_signed': float(np.mean(err) * 1e3)},
        'within_0_5ms': float(np.mean(np.abs(err) <= WITHIN_S)),
        'skipped_ticks': int(skipped.sum()),
        'longest_period_ms': float(np.max(periods) * 1e3),
        'probe_missed_samples': missed,
    }


def latency_stats(joint_states: np.ndarray, commands: np.ndarray) -> Dict[str, object]:
    """Sensor-to-command latency by arrival order (module docstring) [ms]."""
    if len(joint_states) < 2 or len(commands) < 2:
        return {'samples': 0}
    delivery = joint_states[:, 2] - joint_states[:, 1]
    typical = int(np.median(delivery))
    arrival = joint_states[:, 1] + typical       # when a subscriber has it, typically
    order = np.argsort(arrival, kind='stable')
    arrival = arrival[order]
    js_stamp = joint_states[order, 0]
    idx = np.searchsorted(arrival, commands[:, 0], side='left') - 1
    valid = idx >= 0
    latency = (commands[valid, 1] - js_stamp[idx[valid]]) * 1e-6
    out = percentiles(latency)
    out['samples'] = out.pop('n')
    out['joint_state_delivery_ms'] = _delivery(delivery)
    # The command's own way to the probe: late deliveries here with the controller's
    # periods on time are the probe's stall, which the latency above then contains.
    out['command_delivery_ms'] = _delivery(commands[:, 1] - commands[:, 0])
    return out


def _delivery(delivery_ns: np.ndarray) -> Dict[str, float]:
    """Median and p99 [ms] of source-to-probe delivery times, and how many took over 5 ms."""
    return {'median': float(np.median(delivery_ns) * 1e-6),
            'p99': float(np.percentile(delivery_ns, 99) * 1e-6),
            'late_over_5ms': int(np.count_nonzero(delivery_ns > PROBE_LATE_NS))}


def run_config(rate: float, executor: str, duration: float, warmup: float, domain_id: int,
               startup_timeout: float = 30.0, start=None, home: Path = None,
               what: str = 'bench', make_probe=None,
               settings: Dict[str, object] = None) -> Dict[str, object]:
    """
    Start the nodes at ``rate`` with ``executor``, measure ``duration`` s, stop them.

    ``settings`` maps a parameter of ``SETTING_NODE`` to the value its node starts with.

    ``start(namespace, rate, env, home)`` -> {name: Popen} replaces the three nodes by other
    processes that publish ``joint_states`` and ``voltage_command`` (``ros_floor``), in
    ``home`` (default: a new temporary folder), measured by ``make_probe(context, namespace)``
    (default: ``Probe``). ``window_ns`` is the measurement window in ``time.time_ns()``.
    """
    import rclpy
    from rclpy.context import Context
    home = home or Path(tempfile.mkdtemp(prefix=f'trms_{what}_ros_'))
    (home / 'log').mkdir(exist_ok=True)
    env = _environment(domain_id, home, executor)
    namespace = f'/{what}_{os.getpid()}_{int(rate)}_{executor}'
    saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    children = (start(namespace, rate, env, home) if start is not None
                else _start_nodes(namespace, rate, env, home, settings))
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    probe = None
    result = {'rate_hz': rate, 'executor': executor, 'duration_s': duration}
    if start is None:
        result['settings'] = dict(settings or {})
    try:
        probe = (make_probe or Probe)(context, namespace)
        # Both topics seen by the probe itself: under load its discovery of one writer can
        # lag the other's by more than a short measurement.
        probe.spin_for(startup_timeout, until=lambda: min(probe.seen.values()) > 0
                       or any(c.poll() is not None for c in children.values()))
        dead = {n: c.returncode for n, c in children.items() if c.poll() is not None}
        if dead or min(probe.seen.values()) == 0:
            result['error'] = (f'process exited: {dead}' if dead else
                               f'the loop did not close within {startup_timeout:g} s')
            return result
        probe.spin_for(warmup)
        cpu0 = {n: _cpu_seconds(c.pid) for n, c in children.items()}
        wall0 = time.monotonic()
        t0 = time.time_ns()
        probe.recording = True
        probe.spin_for(duration)
        probe.recording = False
        wall = time.monotonic() - wall0
        result['window_ns'] = [t0, time.time_ns()]
        cpu = {n: 100.0 * (_cpu_seconds(c.pid) - cpu0[n]) / wall for n, c in children.items()}
        js = np.array(probe.joint_states, dtype=np.int64).reshape(-1, 4)
        cmd = np.array(probe.commands, dtype=np.int64).reshape(-1, 3)
        result.update({
            'driver': period_stats(js[:, 0], js[:, 3], rate) if len(js) else {'samples': 0},
            'controller': period_stats(cmd[:, 0], cmd[:, 2], rate) if len(cmd)
            else {'samples': 0},
            'latency_ms': latency_stats(js, cmd),
            'cpu_percent': cpu,
        })
        return result
    finally:
        if probe is not None:
            probe.close()
        rclpy.try_shutdown(context=context)
        codes = _stop_nodes(children)
        result['exit_codes'] = codes
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _goals(row: Dict[str, object]) -> List[Dict[str, object]]:
    """Return the goals of one row (issue 12) at a goal rate; [] at the others."""
    rate = row['rate_hz']
    if rate not in GOAL_LATENCY_P99_MS:
        return []
    label = f'{rate:g} Hz' if rate < 1000 else f'{rate / 1000:g} kHz'
    label = f'{label}, {row["executor"]} executor'
    if row.get('settings'):
        label = f'{label}, {settings_label(row["settings"])}'
    floor = row.get('floor', {})
    broken = row.get('error') or floor.get('error')
    if broken:
        return [{'name': f'{label}: loop and floor run', 'target': 'runs',
                 'measured': broken, 'met': False}]
    within = row['driver'].get('within_0_5ms', 0.0)
    lat = row['latency_ms'].get('p99', float('inf'))
    lat_goal = GOAL_LATENCY_P99_MS[rate]
    goals = [
        {'name': f'{label}: driver periods within +/-0.5 ms', 'target': '>= 99.9 %',
         'measured': f'{100 * within:.2f} %', 'met': within >= GOAL_WITHIN},
        {'name': f'{label}: sensor-to-command latency p99', 'target': f'<= {lat_goal:g} ms',
         'measured': f'{lat:.2f} ms', 'met': lat <= lat_goal}]
    if rate == GOAL_RATE:
        cpu = max(row['cpu_percent'].values())
        goals.append({'name': f'{label}: CPU of the busiest node',
                      'target': f'<= {GOAL_CPU_PERCENT:g} % of a core',
                      'measured': f'{cpu:.0f} %', 'met': cpu <= GOAL_CPU_PERCENT})
    ratios = row['vs_floor']
    worst = max(ratios, key=ratios.get)
    goals.append({'name': f'{label}: within {GOAL_VS_FLOOR:g}x of the bare-rclpy floor',
                  'target': f'<= {GOAL_VS_FLOOR:g}x on each figure',
                  'measured': f'worst {worst} {ratios[worst]:.1f}x; ' + ', '.join(
                      f'{k} {v:.1f}x' for k, v in ratios.items() if k != worst),
                  'met': ratios[worst] <= GOAL_VS_FLOOR})
    return goals


def node_cost(calls: int, domain_id: int) -> Dict[str, object]:
    """Run ``benchmarks.node_cost`` in a process of its own; return its result or the error."""
    with tempfile.TemporaryDirectory(prefix='trms_node_cost_') as tmp:
        env = _environment(domain_id, Path(tmp), 'single')
        done = subprocess.run([sys.executable, '-m', 'benchmarks.node_cost', str(calls)],
                              env=env, capture_output=True, text=True, timeout=300,
                              cwd=str(Path(__file__).resolve().parent.parent))
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        return {'error': f'exit {done.returncode}: {done.stderr.strip()[-300:]}'}
    return json.loads(lines[-1])


def run(rates=RATES, executors=EXECUTORS, duration: float = 10.0, warmup: float = 2.0,
        domain_id: int = None, floor: bool = True, node_cost_calls: int = 5000,
        settings=None) -> Dict[str, object]:
    """
    Run every (rate, executor, settings) configuration and the floor; return rows, goals.

    ``settings`` maps an executor to the node settings run with it (default ``SETTINGS``).
    The floor (``ros_floor``) of a rate and executor runs right after the nodes' first
    configuration with them has stopped, so the two never share the cores; the other
    settings of that rate and executor are compared with the same floor.
    ``node_cost`` times our own callbacks alone first (0 calls: skipped).
    """
    from benchmarks import ros_floor
    variants = settings or SETTINGS
    base = domain_id if domain_id is not None else 60 + os.getpid() % 40
    cost = node_cost(node_cost_calls, base) if node_cost_calls else None
    rows = []
    configs = [(r, e, v) for r in rates for e in executors for v in variants.get(e, ({},))]
    floors = {}
    for i, (rate, executor, chosen) in enumerate(configs):
        row = run_config(float(rate), executor, duration, warmup, base + i % 2,
                         settings=chosen)
        if floor:
            if (rate, executor) not in floors:
                floors[rate, executor] = ros_floor.run_config(float(rate), executor, duration,
                                                              warmup, base + i % 2)
            row['floor'] = floors[rate, executor]
            if 'error' not in row and 'error' not in row['floor']:
                row['vs_floor'] = ros_floor.vs_floor(row, row['floor'])
        rows.append(row)
    goals = [g for row in rows for g in _goals(row)] if floor else []
    return {'method': __doc__.split('Method:', 1)[1].strip(),
            'floor_method': ros_floor.__doc__.strip(), 'rows': rows, 'goals': goals,
            'node_cost': cost}


def _setting(text: str):
    """Parse NAME=VALUE of the command line (a parameter of ``SETTING_NODE``)."""
    name, sep, value = text.partition('=')
    if not sep or name not in SETTING_NODE:
        raise argparse.ArgumentTypeError(
            f'expected NAME=VALUE with NAME one of {sorted(SETTING_NODE)}, got {text!r}')
    return name, value


def main(argv=None) -> int:
    """Measure one configuration without its floor: ``python -m benchmarks.ros_loop``."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument('--rate', type=float, default=1000.0, help='[Hz]')
    parser.add_argument('--executor', choices=EXECUTORS, default='events')
    parser.add_argument('--set', type=_setting, action='append', default=[],
                        metavar='NAME=VALUE', help='a node setting (repeatable)')
    parser.add_argument('--duration', type=float, default=10.0, help='[s]')
    args = parser.parse_args(argv)
    row = run_config(args.rate, args.executor, args.duration, 2.0, 60 + os.getpid() % 40,
                     settings=dict(args.set))
    if 'error' in row:
        print(f'{config_label(row)}: {row["error"]}')
        return 1
    d, lat = row['driver'], row['latency_ms']
    print(f'{args.rate:g} Hz, {config_label(row)}: driver periods within +/-0.5 ms '
          f'{100 * d["within_0_5ms"]:.2f} %, skipped ticks {d["skipped_ticks"]}, latency p50 / '
          f'p99 {lat["median"]:.3f} / {lat["p99"]:.3f} ms, CPU ' + ', '.join(
              f'{name} {cpu:.0f} %' for name, cpu in row['cpu_percent'].items()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
