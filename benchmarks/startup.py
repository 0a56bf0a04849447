"""
Start-up: process start to the first joint_states and voltage_command, as the launcher starts.

Method:

* The nodes are started as ``trms_bringup`` starts them (``bringup.start_children``: the
  params file, ``sys.executable -m trms_afc.nodes.<node> --ros-args -r __ns:=NS --params-file
  ...``, this process's environment, own sessions) with their own ROS_DOMAIN_ID,
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a temporary ROS_HOME / ROS_LOG_DIR. A node
  alone is started with the same command line.
* A probe process (``python -m benchmarks.startup --probe``, one per discovery variant: Fast
  DDS reads its XML profile once per process) holds one participant for the whole part; for
  each start it creates a probe node in a new namespace (best effort subscriptions to
  ``joint_states``, ``voltage_command`` and ``reference``), waits 0.3 s, then starts the
  processes. *Time to X* = wall time of the probe's first callback with X - wall time just
  before the first ``Popen``. Beside it: *node up* = the time of the node's first log line
  (written when its constructor is done: imports, rclpy, parameters, the backend), and
  *seen* = when the probe's graph first lists the node (its participant discovered; read
  every 50 ms). The probe waits in rcl between callbacks, so that it takes little CPU
  from the processes it times.
* Targets: ``all`` (the three nodes: first joint state, first command), each node alone:
  the driver (first joint state), the reference generator (first reference) and the
  controller (first command; the probe then publishes joint_states and reference at 100 Hz,
  since the controller commands nothing without them).
* **Cold / warm**: each repeat of a target starts once with a new, empty
  ``PYTHONPYCACHEPREFIX`` and ``NUMBA_CACHE_DIR`` (every Python module compiled from source
  and every kernel compiled by numba, as on the first run after a checkout; the OS page
  cache cannot be dropped without root; a cold start may take up to ``COLD_TIMEOUT_S``),
  then again with the same two (bytecode and machine code cached: warm). Median and best
  over ``repeats``.
* **Discovery variants** (``VARIANTS``), each a Fast DDS XML profile given to every process
  by FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE: ``launcher``, the
  package's ``config/fastdds_discovery.xml`` that ``trms_bringup`` gives its nodes (50
  initial announcements 100 ms apart, then one a second; the goal is on it),
  ``fastdds_defaults`` (no profile: 5 initial announcements 100 ms apart, then one every
  3 s) and ``announce_5s_period_3s`` (50 initial ones, then every 3 s).
"""

import argparse
import json
import os
from pathlib import Path
import re
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Dict
from typing import List

REPO = Path(__file__).resolve().parent.parent
TARGETS = ('all', 'trms_driver', 'afc_controller', 'reference_generator')
# What each target waits for: topic -> name in the results.
EXPECTED = {'all': ('joint_states', 'voltage_command'), 'trms_driver': ('joint_states',),
            'afc_controller': ('voltage_command',), 'reference_generator': ('reference',)}
GOAL_S = 2.0              # warm, first joint state and first command (issue 12)
# A cold start compiles every kernel in three processes at once: a minute on this 2-core
# machine under load. Cut short, it would leave the warm start to compile the rest.
COLD_TIMEOUT_S = 180.0
PROBE_SETTLE_S = 0.3
LOOK_PERIOD = 0.05        # [s] how often the probe reads the graph ('seen')
PROFILE_ENV = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="trms_startup_{name}" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>{count}</count>
            <period><sec>0</sec><nanosec>{period_ns}</nanosec></period>
          </initialAnnouncements>
          <leaseAnnouncement><sec>{lease_s}</sec><nanosec>{lease_ns}</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
"""
# name -> None (defaults) or a Fast DDS profile: initial announcements (count, period [s])
# and the announcement period after them [s].
VARIANTS = {
    'launcher': 'config',      # what trms_bringup gives its nodes: config/fastdds_discovery.xml
    'fastdds_defaults': None,
    'announce_5s_period_3s': {'count': 50, 'period': 0.1, 'lease_announcement': 3.0},
}
LOG_TIME = re.compile(r'^\[[A-Z]+\] \[(\d+\.\d+)\]')


def profile_text(name: str, spec: Dict[str, float]) -> str:
    """Return the Fast DDS XML profile of variant ``name``."""
    lease = spec['lease_announcement']
    return PROFILE_XML.format(name=name, count=int(spec['count']),
                              period_ns=int(round(spec['period'] * 1e9)),
                              lease_s=int(lease), lease_ns=int(round((lease % 1) * 1e9)))


def _first_log_time(path: Path):
    try:
        for line in path.read_text(errors='replace').splitlines():
            m = LOG_TIME.match(line)
            if m:
                return float(m.group(1))
    except OSError:
        pass
    return None


class _StartProbe:
    """One probe node per start: first arrival of each topic, first sight of each node."""

    def __init__(self, context, namespace: str, feed: bool):
        import rclpy
        from rclpy.qos import HistoryPolicy
        from rclpy.qos import QoSProfile
        from rclpy.qos import ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from trms_afc.ros import messages
        self.node = rclpy.create_node('startup_probe', context=context, namespace=namespace)
        self.namespace = namespace
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        self.first: Dict[str, float] = {}
        self.seen: Dict[str, float] = {}
        for topic, kind in (('voltage_command', Float64MultiArray), ('reference', JointState),
                            ('joint_states', JointState)):
            if feed and topic != 'voltage_command':
                continue   # our own feed
            self.node.create_subscription(kind, topic, self._first(topic), qos)
        if feed:
            js = self.node.create_publisher(JointState, 'joint_states', qos)
            ref = self.node.create_publisher(JointState, 'reference', qos)

            def publish():
                stamp = self.node.get_clock().now().to_msg()
                js.publish(messages.joint_state(stamp, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)))
                ref.publish(messages.joint_state(stamp, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)))

            self.node.create_timer(0.01, publish)

    def _first(self, topic: str):
        def callback(msg):
            self.first.setdefault(topic, time.time())
        return callback

    def look(self, names) -> None:
        """Note the first time each of ``names`` is in the graph (in our namespace)."""
        if len(self.seen) == len(names):
            return
        now = time.time()
        for name, ns in self.node.get_node_names_and_namespaces():
            if ns == self.namespace and name in names:
                self.seen.setdefault(name, now)


def _start(target: str, namespace: str, log_dir: Path):
    from trms_afc.tools import bringup
    args = bringup.parse_args(['--namespace', namespace])
    changes = bringup.overrides(args)
    if target == 'all':
        return bringup.start_children(args, changes, log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    module = bringup.NODES[target][0]
    cmd = ([sys.executable, '-m', f'trms_afc.nodes.{module}']
           + bringup.ros_args(target, args, changes[target]))
    with open(log_dir / f'{target}.log', 'wb') as log:
        return {target: subprocess.Popen(cmd, env=dict(os.environ), stdin=subprocess.DEVNULL,
                                         stdout=log, stderr=subprocess.STDOUT,
                                         start_new_session=True)}


def _one_start(context, executor, target: str, index: int, cache: Path, folder: Path,
               timeout: float) -> Dict[str, object]:
    from trms_afc.tools import bringup
    namespace = f'/startup_{os.getpid()}_{index}'
    probe = _StartProbe(context, namespace, feed=target == 'afc_controller')
    executor.add_node(probe.node)
    names = tuple(bringup.NODES) if target == 'all' else (target,)
    expected = EXPECTED[target]
    out = {'target': target}
    children = {}
    log_dir = folder / f'start_{index}'
    try:
        deadline = time.monotonic() + PROBE_SETTLE_S
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        os.environ['PYTHONPYCACHEPREFIX'] = str(cache)
        os.environ['NUMBA_CACHE_DIR'] = str(cache / 'numba')
        t0 = time.time()
        children = _start(target, namespace, log_dir)
        deadline = time.monotonic() + timeout
        next_look = 0.0
        while time.monotonic() < deadline and not all(t in probe.first for t in expected):
            # A light probe: waiting in rcl, the graph read every LOOK_PERIOD, so that the
            # probe does not take a core from the processes it times (2 cores here).
            executor.spin_once(timeout_sec=0.02)
            if time.monotonic() >= next_look:
                probe.look(names)
                next_look = time.monotonic() + LOOK_PERIOD
            if any(c.poll() is not None for c in children.values()):
                out['error'] = 'exited: ' + ', '.join(
                    n for n, c in children.items() if c.poll() is not None)
                break
        if 'error' not in out and not all(t in probe.first for t in expected):
            out['error'] = f'no {", ".join(t for t in expected if t not in probe.first)} ' \
                           f'within {timeout:g} s'
        out['first_s'] = {t: v - t0 for t, v in probe.first.items()}
        out['seen_s'] = {n: v - t0 for n, v in probe.seen.items()}
    finally:
        os.environ.pop('PYTHONPYCACHEPREFIX', None)
        os.environ.pop('NUMBA_CACHE_DIR', None)
        t0 = locals().get('t0', time.time())
        executor.remove_node(probe.node)
        probe.node.destroy_node()
        if children:
            out['exit_codes'] = bringup.stop_children(children, 5.0)
    up = {n: _first_log_time(log_dir / f'{n}.log') for n in names}
    out['node_up_s'] = {n: v - t0 for n, v in up.items() if v is not None}
    return out


def probe_main(config: Dict[str, object]) -> Dict[str, object]:
    """Run every start of one variant in this process (the probe); return the samples."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    # A node of our own first: the participant then exists before any start.
    holder = rclpy.create_node('startup_holder', context=context)
    executor.add_node(holder)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    folder = Path(config['folder'])
    samples = []
    index = 0
    try:
        for repeat in range(config['repeats']):
            for target in config['targets']:
                cache = Path(tempfile.mkdtemp(prefix='pycache_', dir=folder))
                for phase in ('cold', 'warm'):
                    timeout = config['timeout']
                    if phase == 'cold':
                        timeout = max(timeout, COLD_TIMEOUT_S)
                    sample = _one_start(context, executor, target, index, cache, folder,
                                        timeout)
                    sample.update(phase=phase, repeat=repeat)
                    samples.append(sample)
                    index += 1
    finally:
        executor.remove_node(holder)
        holder.destroy_node()
        rclpy.try_shutdown(context=context)
    return {'samples': samples}


def _environment(domain_id: int, home: Path, variant: str) -> Dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_HOME=str(home), ROS_LOG_DIR=str(home / 'log'), PYTHONUNBUFFERED='1')
    # PYTHONDONTWRITEBYTECODE would keep the cold start from writing the bytecode the warm
    # one is to read: every start would compile every module.
    for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'TRMS_EXECUTOR',
                 'PYTHONPYCACHEPREFIX', 'PYTHONDONTWRITEBYTECODE') + PROFILE_ENV:
        env.pop(name, None)
    spec = VARIANTS[variant]
    if spec == 'config':
        from trms_afc.tools import bringup
        bringup.use_discovery_profile(env)
    elif spec is not None:
        path = home / f'fastdds_{variant}.xml'
        path.write_text(profile_text(variant, spec))
        env.update({name: str(path) for name in PROFILE_ENV})
    return env


def _summary(samples: List[Dict[str, object]]) -> Dict[str, object]:
    """Median and best of each figure, per target and phase [s]."""
    out = {}
    for target in TARGETS:
        for phase in ('cold', 'warm'):
            rows = [s for s in samples if s['target'] == target and s['phase'] == phase]
            if not rows:
                continue
            entry = {'starts': len(rows), 'failed': sum('error' in r for r in rows)}
            for kind in ('first_s', 'node_up_s', 'seen_s'):
                keys = sorted({k for r in rows for k in r.get(kind, {})})
                entry[kind] = {}
                for key in keys:
                    values = [r[kind][key] for r in rows if key in r.get(kind, {})]
                    entry[kind][key] = {'median': statistics.median(values),
                                        'best': min(values), 'worst': max(values),
                                        'values': values}
            out.setdefault(target, {})[phase] = entry
    return out


def run(repeats: int = 3, variants=tuple(VARIANTS), targets=TARGETS, timeout: float = 20.0,
        domain_id: int = None) -> Dict[str, object]:
    """Measure every target cold and warm, ``repeats`` times, under each discovery variant."""
    base = domain_id if domain_id is not None else 140 + os.getpid() % 40
    result = {'method': __doc__.split('Method:', 1)[1].strip(), 'repeats': repeats,
              'variants': {}, 'profiles': {}}
    for i, variant in enumerate(variants):
        home = Path(tempfile.mkdtemp(prefix=f'trms_bench_startup_{variant}_'))
        (home / 'log').mkdir()
        env = _environment(base + i, home, variant)
        config = {'repeats': repeats, 'targets': list(targets), 'timeout': timeout,
                  'folder': str(home)}
        out_file = home / 'samples.json'
        done = subprocess.run([sys.executable, '-m', 'benchmarks.startup', '--probe',
                               json.dumps(config), '--out', str(out_file)], cwd=REPO, env=env,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=60 + repeats * len(targets) * (
                                  timeout + COLD_TIMEOUT_S + 30))
        entry = {'profile': VARIANTS[variant]}
        if done.returncode != 0 or not out_file.exists():
            entry['error'] = f'probe exited with {done.returncode}: {done.stderr[-2000:]}'
        else:
            samples = json.loads(out_file.read_text())['samples']
            entry.update(samples=samples, summary=_summary(samples))
        result['variants'][variant] = entry
        if isinstance(VARIANTS[variant], dict):
            result['profiles'][variant] = profile_text(variant, VARIANTS[variant])
    result['goals'] = _goals(result)
    return result


def _goals(result: Dict[str, object]) -> List[Dict[str, object]]:
    """Warm start to first joint state and first command < 2 s, as the launcher starts them."""
    variant = 'launcher'
    entry = result['variants'].get(variant)
    goals = []
    for topic, label in (('joint_states', 'first joint state'),
                         ('voltage_command', 'first command')):
        name = f'start-up, three nodes: process start to {label} (warm, median)'
        fig = (((entry or {}).get('summary') or {}).get('all', {}).get('warm', {})
               .get('first_s', {}).get(topic))
        if fig is None:
            goals.append({'name': name, 'target': f'< {GOAL_S:g} s',
                          'measured': (entry or {}).get('error', 'not measured')[:200],
                          'met': False})
            continue
        goals.append({'name': name, 'target': f'< {GOAL_S:g} s',
                      'measured': f'{fig["median"]:.2f} s (best {fig["best"]:.2f} s)',
                      'met': fig['median'] < GOAL_S})
    return goals


def main(argv=None) -> int:
    """``python -m benchmarks.startup``: the whole part, or (``--probe``) one variant."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--probe', metavar='JSON', help='(internal) run one variant here')
    parser.add_argument('--out', type=Path, help='where to write the JSON')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--variants', default=','.join(VARIANTS))
    args = parser.parse_args(argv)
    if args.probe:
        doc = probe_main(json.loads(args.probe))
    else:
        doc = run(repeats=args.repeats, variants=tuple(args.variants.split(',')))
    text = json.dumps(doc, indent=2) + '\n'
    if args.out:
        args.out.write_text(text)
    else:
        print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
