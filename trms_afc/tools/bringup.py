"""
``trms_bringup``: start the rig's three nodes, watch the run, stop cleanly, report.

Plain Python (no ``launch``). Each node runs as its own process, ``sys.executable -m
trms_afc.<node> --ros-args -r __ns:=NS --params-file CONFIG -p name:=value ...`` with this
process's environment, its output in ``OUT/logs/<node>.log``; ``--single-process`` runs the
three nodes in this process on one executor instead. A ``trms_monitor`` node prints a status
line about 4 times a second; when the loop is closed it switches the wind on through the
driver's ``~/enable_wind`` (unless ``--no-wind``), restarts the reference clock and records
for ``--duration`` seconds (0: until Ctrl-C).

A ``trms_recorder`` node on the same executor records every trms topic to the rosbag2
(MCAP) folder ``--record`` (default ``OUT/bag``; ``--no-record``: none) and, with ``--csv``,
one CSV file per topic; the start of the run is stored in the bag. A previous recording at
a default path is replaced, like the plot; an explicit path must not exist.

Ctrl-C (or SIGTERM) is forwarded: the children run in their own sessions, so they get
SIGINT from here, then SIGTERM and SIGKILL if they do not exit within ``--stop-timeout``.
The children also get SIGTERM if this process dies. The bag is closed on the way out
whatever stops the run. At the end ``plot.plot_recording`` (what ``trms_plot`` runs) reads
the bag back, prints the RMSE per axis and writes ``OUT/trms_run.png`` (reference vs angle
per axis, voltages, errors, wind) and ``OUT/trms_run.csv`` (the run sampled at every joint
state); without a recording the monitor's samples are reported the same way.
"""

import argparse
import ctypes
import importlib
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time
from typing import Dict
from typing import List
from typing import Optional
from typing import Tuple

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger
import yaml

from trms_afc.schema import interfaces
from trms_afc.schema import common
from trms_afc.schema import parameters
from trms_afc.tools import plot
from trms_afc.ros import recording
from trms_afc.tools import run_report
from trms_afc.control.reference import KINDS
from trms_afc.simulation import records
from trms_afc.physics.plant import U_LIMIT
from trms_afc.ros.executor import make_executor
from trms_afc.ros.executor import shut_down_under_us
from trms_afc.ros.executor import spin
from trms_afc.ros.executor import StopSignals

# node name -> (module, class) of trms_afc
NODES = {interfaces.DRIVER: ('trms_driver', 'TrmsDriver'),
         interfaces.CONTROLLER: ('afc_controller', 'AfcController'),
         interfaces.REFERENCE: ('reference_generator', 'ReferenceGenerator')}
STOP_ORDER = (interfaces.CONTROLLER, interfaces.REFERENCE, interfaces.DRIVER)
PR_SET_PDEATHSIG = 1
DISCOVERY_RANGES = ('localhost', 'subnet')
PREVIOUS_RECORDING = ('metadata.yaml', recording.RUN_INFO)   # besides *.mcap and *.csv
DDS_PROFILE_ENV = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')
DISCOVERY_PROFILE = 'fastdds_discovery.xml'


def config_file(name: str) -> Path:
    """Return config/``name`` of the source tree or the installed share directory."""
    source = Path(__file__).resolve().parents[2] / 'config' / name
    if source.is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('trms_afc')) / 'config' / name
    except (ImportError, LookupError, ValueError):
        return source


def default_config() -> Path:
    """Return config/trms_afc.yaml of the source tree or the installed share directory."""
    return config_file('trms_afc.yaml')


def use_discovery_profile(environ) -> str:
    """
    Give ``environ`` the package's Fast DDS discovery profile unless it names one already.

    Returns the profile in use ('' for none). config/fastdds_discovery.xml says why.
    """
    given = next((environ[k] for k in DDS_PROFILE_ENV if environ.get(k)), '')
    if given:
        return given
    profile = config_file(DISCOVERY_PROFILE)
    if not profile.is_file():
        return ''
    for key in DDS_PROFILE_ENV:
        environ[key] = str(profile)
    return str(profile)


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the command line."""
    p = argparse.ArgumentParser(prog='trms_bringup', description=__doc__.split('\n')[1])
    p.add_argument('--controller', choices=common.CONTROLLERS,
                   help='controller (default: the params file, afc)')
    p.add_argument('--wind', action=argparse.BooleanOptionalAction, default=True,
                   help='switch the wind on through ~/enable_wind at start (default: on)')
    p.add_argument('--wind-speed', type=float, metavar='M/S',
                   help='wind.mean_speed (default: the params file, 3.8 m/s)')
    p.add_argument('--duration', type=float, default=30.0, metavar='S',
                   help='recorded seconds after the loop is closed; 0 = until Ctrl-C '
                        '(default: 30)')
    p.add_argument('--namespace', default='', metavar='NS', help='namespace of every node')
    for axis in common.AXES:
        p.add_argument(f'--{axis}-kind', choices=KINDS, help=f'{axis}.kind')
        for field in ('amplitude', 'period', 'offset', 'start'):
            p.add_argument(f'--{axis}-{field}', type=float, metavar='X', help=f'{axis}.{field}')
    p.add_argument('--set', action='append', default=[], metavar='NODE:NAME=VALUE',
                   help='any other parameter, e.g. trms_driver:rate_hz=1000.0 (repeatable)')
    p.add_argument('--params-file', type=Path, default=default_config(), metavar='YAML',
                   help='parameters of the three nodes (default: %(default)s)')
    p.add_argument('--gains', type=Path, metavar='JSON',
                   help='the controller gains of a trms_tune record (its --out); they '
                        'replace those of the params file')
    p.add_argument('--out', type=Path, default=Path('out'), metavar='DIR',
                   help='where the plot, CSV, recording and logs go (default: out/)')
    p.add_argument('--record', type=Path, metavar='DIR',
                   help='rosbag2 (MCAP) folder of every trms topic (default: OUT/bag)')
    p.add_argument('--no-record', action='store_true', help='no bag')
    p.add_argument('--csv', nargs='?', const='', metavar='DIR',
                   help='also one CSV file per topic (default DIR: OUT/csv)')
    p.add_argument('--single-process', action='store_true',
                   help='run the three nodes in this process on one executor')
    p.add_argument('--startup-timeout', type=float, default=30.0, metavar='S',
                   help='longest wait for the loop to close (default: 30)')
    p.add_argument('--stop-timeout', type=float, default=5.0, metavar='S',
                   help='wait after SIGINT before SIGTERM, and again before SIGKILL')
    p.add_argument('--quiet', action='store_true', help='no status line')
    p.add_argument('--discovery', choices=DISCOVERY_RANGES,
                   help='who may see the rig: localhost (this machine only) or subnet (any '
                        'computer of the local network, for remote telemetry); sets '
                        'ROS_AUTOMATIC_DISCOVERY_RANGE for every node (default: the '
                        "environment's, which scripts/env.sh sets to localhost)")
    return p.parse_args(argv)


def overrides(args: argparse.Namespace) -> Dict[str, Dict[str, object]]:
    """Collect ``{node: {parameter: value}}`` from the options; each checked by the schema."""
    out = {node: {} for node in parameters.SCHEMAS}
    if args.controller:
        out[interfaces.CONTROLLER]['controller'] = args.controller
    if args.wind_speed is not None:
        out[interfaces.DRIVER]['wind.mean_speed'] = float(args.wind_speed)
    for axis in common.AXES:
        for field in ('kind', 'amplitude', 'period', 'offset', 'start'):
            value = getattr(args, f'{axis}_{field}')
            if value is not None:
                out[interfaces.REFERENCE][f'{axis}.{field}'] = value
    if args.gains is not None:
        out[interfaces.CONTROLLER].update(tuned_gains(args.gains))
    for item in args.set:
        node, sep, rest = item.partition(':')
        name, eq, text = rest.partition('=')
        if not (sep and eq) or node not in out:
            raise ValueError(f'--set {item!r}: expected NODE:NAME=VALUE with NODE one of '
                             f'{sorted(out)}')
        spec = common.find(parameters.SCHEMAS[node], name)
        value = yaml.safe_load(text)
        if spec.type is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        out[node][name] = value
    for node, changes in out.items():
        reason = common.reject_reason(parameters.SCHEMAS[node], {}, changes)
        if reason:
            raise ValueError(f'{node}: {reason}')
    return out


def tuned_gains(path: Path) -> Dict[str, float]:
    """Return the controller parameters of a trms_tune record: ``{'afc.pitch.lam': x}``."""
    try:
        record = records.read_record(path)
    except ValueError as err:
        raise ValueError(f'--gains {err}') from None
    return {f'{kind}.{axis}.{name}': value for kind, axes in record.items()
            for axis, gains in axes.items() for name, value in gains.items()}


def ros_args(node: str, args: argparse.Namespace, changes: Dict[str, object]) -> List[str]:
    """Build the ``--ros-args ...`` of one node: namespace, params file, overrides."""
    out = ['--ros-args']
    if args.namespace:
        out += ['-r', f'__ns:={_absolute(args.namespace)}']
    if args.params_file:
        out += ['--params-file', str(args.params_file)]
    for name, value in changes.items():
        out += ['-p', f'{name}:={parameters.format_value(value)}']
    return out


def recording_paths(args: argparse.Namespace) -> Tuple[Optional[Path], Optional[Path]]:
    """Return the bag folder and the CSV folder of the run (None: not written)."""
    bag = None if args.no_record else (args.record or args.out / 'bag')
    csv = None if args.csv is None else (Path(args.csv) if args.csv else args.out / 'csv')
    return bag, csv


def make_room(path: Path, default: bool) -> str:
    """
    Clear the way for a new recording at ``path``; return why it cannot be, or ''.

    A previous recording at a default path (only ``*.mcap``, ``*.csv``, ``metadata.yaml``
    and ``run.yaml`` files) is removed; anything else that exists is left alone.
    """
    if not path.exists():
        return ''
    previous = path.is_dir() and all(
        p.is_file() and (p.name in PREVIOUS_RECORDING or p.suffix in ('.mcap', '.csv'))
        for p in path.iterdir())
    if default and previous:
        shutil.rmtree(path)
        return ''
    return f'{path} exists already: choose another folder (a recording never overwrites)'


def _absolute(namespace: str) -> str:
    return namespace if namespace.startswith('/') else '/' + namespace


def _die_with_parent() -> None:
    """In the child, before exec: get SIGTERM when the parent dies (Linux only)."""
    try:
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def start_children(args, changes, log_dir: Path) -> Dict[str, subprocess.Popen]:
    """Start the three node processes (own sessions, os.environ, output to log files)."""
    log_dir.mkdir(parents=True, exist_ok=True)
    children = {}
    for node, (module, _) in NODES.items():
        cmd = ([sys.executable, '-m', f'trms_afc.nodes.{module}']
               + ros_args(node, args, changes[node]))
        with open(log_dir / f'{node}.log', 'wb') as log:
            children[node] = subprocess.Popen(
                cmd, env=dict(os.environ), stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True,
                preexec_fn=_die_with_parent if sys.platform.startswith('linux') else None)
    return children


def stop_children(children: Dict[str, subprocess.Popen], timeout: float) -> Dict[str, int]:
    """SIGINT every child, then SIGTERM, then SIGKILL, each after ``timeout``; return codes."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [n for n in STOP_ORDER if n in children and children[n].poll() is None]
        if not alive:
            break
        if sig != signal.SIGINT:
            print(f'[bringup] {", ".join(alive)} still running: {signal.Signals(sig).name}')
        if sig == signal.SIGKILL:
            # Every node dumps its threads' Python stacks into its log on SIGUSR1
            # (faulthandler): the log then says where it hung.
            for n in alive:
                children[n].send_signal(signal.SIGUSR1)
            time.sleep(0.5)
        for n in alive:
            children[n].send_signal(sig)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(children[n].poll() is None for n in alive):
            time.sleep(0.05)
    return {n: c.wait() for n, c in children.items()}


def _log_tail(path: Path, lines: int = 15) -> str:
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''


def call_service(executor, client, request, timeout: float = 5.0):
    """Call ``client`` while spinning ``executor``; return the response or None."""
    if not client.wait_for_service(timeout_sec=timeout):
        return None
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    spin(executor, until=lambda: future.done() or time.monotonic() > deadline, slice_sec=0.02)
    return future.result() if future.done() else None


def _announce(what: str, response) -> None:
    print(f'[bringup] {what}: {response.message if response is not None else "no answer"}')


def run(args: argparse.Namespace) -> int:
    """Bring the rig up, run it, stop it, report; return the exit status."""
    from trms_afc.nodes.trms_monitor import print_status
    from trms_afc.nodes.trms_monitor import TrmsMonitor
    try:
        changes = overrides(args)
    except (ValueError, KeyError) as err:
        print(f'[bringup] error: {err}', file=sys.stderr)
        return 2
    # The run starts at the reference restart below, once the loop has closed.
    changes[interfaces.REFERENCE].setdefault('hold_until_restart', True)
    if args.discovery:
        # Before the children start and before rclpy.init: both read it from here.
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = args.discovery.upper()
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
    # Also before the children and rclpy.init: Fast DDS reads its profile once per process.
    use_discovery_profile(os.environ)
    args.out.mkdir(parents=True, exist_ok=True)
    bag, csv_dir = recording_paths(args)
    for path, default in ((bag, args.record is None), (csv_dir, args.csv == '')):
        reason = make_room(path, default) if path is not None else ''
        if reason:
            print(f'[bringup] error: {reason}', file=sys.stderr)
            return 2
    children = {}
    if not args.single_process:
        children = start_children(args, changes, args.out / 'logs')
        print(f'[bringup] started {", ".join(f"{n} (pid {c.pid})" for n, c in children.items())}'
              f'; logs in {args.out / "logs"}')
    context = Context()
    # Our own signal handling, as in every node (ros.executor): rclpy's shuts the context
    # down from a signal thread while a take is running, which then fails with an error.
    stop = StopSignals()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    monitor = recorder = None
    status = 0
    try:
        if args.single_process:
            nodes = [_node_class(n)(context=context, cli_args=ros_args(n, args, changes[n]))
                     for n in NODES]
        namespace = _absolute(args.namespace or '/')
        if bag is not None or csv_dir is not None:
            from trms_afc.nodes.trms_recorder import TrmsRecorder
            recorder = TrmsRecorder(bag=bag, csv_dir=csv_dir, context=context,
                                    namespace=namespace)
            recorder.writer.set_info(recording.U_LIMIT, _u_limit(changes))
            nodes.append(recorder)
        printer = None if args.quiet else print_status
        monitor = TrmsMonitor(printer=printer, context=context, namespace=namespace)
        nodes.append(monitor)
        executor = make_executor(context)
        for node in nodes:
            executor.add_node(node)
        status = _run_loop(args, executor, monitor, children, stop, recorder)
        if stop.poll():
            print(f'\n[bringup] interrupted ({stop.received.name}): stopping')
    except (KeyboardInterrupt, ExternalShutdownException):
        print('\n[bringup] interrupted: stopping')
    except Exception:
        if not shut_down_under_us(context):
            raise
        print('\n[bringup] interrupted: stopping')
    finally:
        for node in nodes:      # a driver in this process: 0 V before anything else
            if hasattr(node, 'halt'):
                node.halt('bringup stopping')
        codes = stop_children(children, args.stop_timeout) if children else {}
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        stop.close()
    for node, code in codes.items():
        if code not in (0, -signal.SIGINT, -signal.SIGTERM):
            print(f'[bringup] {node} exited with {code}; last lines of its log:\n'
                  + _log_tail(args.out / 'logs' / f'{node}.log'))
    if monitor is not None and monitor.recording:
        if _report(args, monitor, changes, bag or csv_dir) is None and status == 0:
            status = 1
    elif status == 0:
        print('[bringup] nothing was recorded')
        status = 1
    return status


def _node_class(node: str):
    module, cls = NODES[node]
    return getattr(importlib.import_module(f'trms_afc.nodes.{module}'), cls)


def _dead_child(children) -> str:
    for node, child in children.items():
        if child.poll() is not None:
            return node
    return ''


def _run_loop(args, executor, monitor, children, stop, recorder=None) -> int:
    deadline = time.monotonic() + args.startup_timeout
    spin(executor, until=lambda: (monitor.ready() or _dead_child(children) or stop.poll()
                                  or time.monotonic() > deadline), slice_sec=0.05)
    if stop.poll():
        return 0
    if not monitor.ready():
        dead = _dead_child(children)
        print(f'[bringup] {dead + " exited" if dead else "the loop did not close"} '
              f'within {args.startup_timeout:g} s (seen: {sorted(monitor.seen)})')
        return 1
    _announce('enable_wind', call_service(executor, monitor.wind_client,
                                          SetBool.Request(data=args.wind)))
    _announce('reference restart', call_service(executor, monitor.restart_client,
                                                Trigger.Request()))
    monitor.start_recording()
    if recorder is not None:
        recorder.mark_start()
    print(f'[bringup] loop closed; recording '
          f'{"until Ctrl-C" if args.duration <= 0 else f"{args.duration:g} s"}')
    spin(executor, until=lambda: ((args.duration > 0 and monitor.elapsed >= args.duration)
                                  or bool(_dead_child(children)) or stop.poll()),
         slice_sec=0.05)
    if not args.quiet:
        print()
    dead = _dead_child(children)
    if dead:
        print(f'[bringup] {dead} exited during the run')
        return 1
    return 0


def _u_limit(changes) -> float:
    return changes[interfaces.DRIVER].get('u_limit', U_LIMIT)


def _report(args, monitor, changes, source: Optional[Path]):
    """Report the run from its recording ``source`` (as ``trms_plot`` does) or the monitor."""
    kind = monitor.controller_kind or args.controller or ''
    title = f'trms_bringup ({kind or "controller"}, wind {"on" if args.wind else "off"})'
    out = {'png': args.out / 'trms_run.png', 'csv': args.out / 'trms_run.csv',
           'u_limit': _u_limit(changes), 'title': title, 'kind': kind,
           'log': lambda line: print(f'[bringup] {line}')}
    if source is None:
        return run_report.report(monitor.series(), **out)
    try:
        return plot.plot_recording(source, **out)
    except plot.READ_ERRORS as err:
        print(f'[bringup] cannot read the recording {source}: {err}')
        return None


def main(argv=None) -> int:
    """Entry point of ``trms_bringup``."""
    return run(parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
