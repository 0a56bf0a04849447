"""
Before and after: the figures two ``benchmarks.run`` results have in common, side by side.

``python -m benchmarks.compare BEFORE/results.json AFTER/results.json`` prints a Markdown
table. BEFORE may come from an older commit whose results.json lacks some sections (the
start-up part, the bare-rclpy floor, the tuned ROS settings): a figure missing from either
file is left out, so the table compares like with like. The ROS rows compare the default
settings of each rate and executor only. How to measure an older commit on this machine
(the README, "Benchmarks"): check it out in a git worktree and run its own
``python -m benchmarks.run`` with ``PYTHONPATH`` pointing at the worktree.
"""

import argparse
import json
from pathlib import Path
import sys
from typing import Callable
from typing import Dict
from typing import List
from typing import Optional
from typing import Tuple

# (label, unit, how to read it from a results.json, True if larger is better)
Figure = Tuple[str, str, Callable[[dict], Optional[float]], bool]


def _get(doc: dict, *keys) -> Optional[float]:
    for key in keys:
        if not isinstance(doc, dict) or key not in doc:
            return None
        doc = doc[key]
    return float(doc) if isinstance(doc, (int, float)) else None


def _batch(workers: int) -> Callable[[dict], Optional[float]]:
    def read(doc):
        for row in doc.get('simulation', {}).get('batch', []):
            if row.get('workers') == workers:
                return _get(row, 'aggregate_real_time_factor')
        return None
    return read


def _ros_row(doc: dict, rate: float, executor: str) -> dict:
    """Return the ROS row of ``rate`` and ``executor`` at the default settings ({}: none)."""
    for row in doc.get('ros_loop', {}).get('rows', []):
        if (row.get('rate_hz') == rate and row.get('executor') == executor
                and not row.get('settings')):
            return row
    return {}


def _ros(rate: float, executor: str, *keys) -> Callable[[dict], Optional[float]]:
    return lambda doc: _get(_ros_row(doc, rate, executor), *keys)


def _ros_busiest(rate: float, executor: str) -> Callable[[dict], Optional[float]]:
    def read(doc):
        cpu = _ros_row(doc, rate, executor).get('cpu_percent') or {}
        return max(cpu.values()) if cpu else None
    return read


def _tracking(scenario: str, key: str) -> Callable[[dict], Optional[float]]:
    def read(doc):
        for row in doc.get('tracking', {}).get('rows', []):
            if row.get('scenario') == scenario:
                return _get(row, key)
        return None
    return read


def figures() -> List[Figure]:
    """Return every figure the comparison looks for, in the order of the table."""
    out = [
        ('AFC step, both axes, median', 'us',
         lambda d: _get(d, 'control_step', 'rows', 'afc', 'median'), False),
        ('PID step, both axes, median', 'us',
         lambda d: _get(d, 'control_step', 'rows', 'pid', 'median'), False),
        ('simple-pid step, both axes, median', 'us',
         lambda d: _get(d, 'control_step', 'rows', 'simple_pid', 'median'), False),
        ('AFC step / simple-pid step', 'x',
         lambda d: _get(d, 'control_step', 'afc_over_simple_pid'), False),
        ('PID step / simple-pid step', 'x',
         lambda d: _get(d, 'control_step', 'pid_over_simple_pid'), False),
        ('single 60 s AFC run, real-time factor', 'x',
         lambda d: _get(d, 'simulation', 'single', 'rows', 'afc', 'real_time_factor'), True),
        ('single 60 s PID run, real-time factor', 'x',
         lambda d: _get(d, 'simulation', 'single', 'rows', 'pid', 'real_time_factor'), True),
        ('60 s open loop, ours, real-time factor', 'x',
         lambda d: _get(d, 'simulation', 'open_loop', 'ours', 'real_time_factor'), True),
        ('open loop: ours / python-control speed', 'x',
         lambda d: _get(d, 'simulation', 'open_loop', 'speedup_ours_over_python_control'),
         True),
        ('batch of 1000 AFC variants, 1 process, aggregate', 'x', _batch(1), True),
        ('batch of 1000 AFC variants, 2 processes, aggregate', 'x', _batch(2), True),
    ]
    for rate in (200.0, 500.0, 1000.0):
        for executor in ('single', 'events'):
            name = f'{rate:.0f} Hz, {executor}'
            out += [
                (f'{name}: driver periods within +/-0.5 ms', '%',
                 lambda d, r=_ros(rate, executor, 'driver', 'within_0_5ms'):
                 None if r(d) is None else 100.0 * r(d), True),
                (f'{name}: sensor-to-command latency p50', 'ms',
                 _ros(rate, executor, 'latency_ms', 'median'), False),
                (f'{name}: sensor-to-command latency p99', 'ms',
                 _ros(rate, executor, 'latency_ms', 'p99'), False),
                (f'{name}: CPU of the busiest node', '% of a core',
                 _ros_busiest(rate, executor), False),
            ]
    for scenario in ('test4_step_wind', 'test4_sine_wind', 'test4_triangle_wind'):
        out.append((f'{scenario}: AFC/PID (raw reference)', '',
                    _tracking(scenario, 'ratio_raw'), False))
    return out


def _meta(doc: dict) -> str:
    meta = doc.get('meta', {})
    load = meta.get('load_average_start')
    load = ' / '.join(f'{v:.2f}' for v in load) if load else '?'
    return f'{meta.get("command", "?")} at {meta.get("started", "?")} (load {load})'


def table(before: dict, after: dict) -> str:
    """Return the Markdown table of the figures both ``before`` and ``after`` have."""
    lines = [f'Before: {_meta(before)}.', f'After: {_meta(after)}.', '',
             '| figure | unit | before | after | after / before |', '|---|---|---|---|---|']
    for label, unit, read, larger_better in figures():
        b, a = read(before), read(after)
        if b is None or a is None:
            continue
        ratio = f'{a / b:.2f}' if b else ''
        better = (a > b) == larger_better if a != b else None
        mark = '' if better is None else (' (better)' if better else ' (worse)')
        lines.append(f'| {label} | {unit} | {b:.4g} | {a:.4g} | {ratio}{mark} |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    """Entry point: ``python -m benchmarks.compare BEFORE AFTER``."""
    parser = argparse.ArgumentParser(description='Compare two benchmarks.run results.json.')
    parser.add_argument('before', type=Path)
    parser.add_argument('after', type=Path)
    args = parser.parse_args(argv)
    docs: Dict[str, dict] = {}
    for name in ('before', 'after'):
        path = getattr(args, name)
        try:
            docs[name] = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            parser.error(f'{name}: cannot read {path}: {err}')
        if not isinstance(docs[name], dict) or 'meta' not in docs[name]:
            parser.error(f'{name}: {path} is not a benchmarks.run results.json (no "meta")')
    sys.stdout.write(table(docs['before'], docs['after']))
    return 0


if __name__ == '__main__':
    sys.exit(main())
