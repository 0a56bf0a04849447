"""
Run the trms_afc benchmark suite and write ``results.json`` and ``results.md``.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.run                 # everything, ~5 min on 2 cores
    .venv/bin/python -m benchmarks.run --only control,simulation
    .venv/bin/python -m benchmarks.run --quick --out /tmp/bench   # tiny sizes (smoke test)

Parts: ``control`` (control-step cost), ``simulation`` (single run, open loop against
python-control, batch), ``tracking`` (Table III), ``profile`` (cProfile of the hot paths),
``startup`` (process start to first joint state and command, cold and warm) and ``ros``
(the three nodes at 200/500/1000 Hz with both executors, each beside the bare-rclpy floor
of ``ros_floor``). Run it on a quiet
machine: every timing is wall-clock, and the load average at start and end is recorded.

``results.json``::

    {"meta": {"command", "started", "wall_time_s", "quick", "source": {"commit",
              "modified"} or null, "machine": {"cpu_model",
              "logical_cores", "usable_cores", "platform", "versions", ...},
              "load_average_start", "load_average_end"},
     "control_step": {"rows": {"afc", "afc_one_axis", "pid", "simple_pid", "timer_overhead",
                      "empty_kernel_14_args", "empty_kernel_11_args":
                      {"median", "p99", "p99_9", "min", "max", "mean"} [us]}, "goals"},
     "simulation": {"single", "open_loop", "batch": [...], "goals"},
     "ros_loop": {"rows": [{"rate_hz", "executor", "driver", "controller", "latency_ms",
                  "cpu_percent", "floor", "vs_floor"}], "method", "floor_method", "goals",
                  "node_cost": {"driver_tick", "controller_joint_state", "controller_tick"}},
     "startup": {"variants": {name: {"profile", "samples", "summary"}}, "method", "goals"},
     "tracking": {"rows": [{"scenario", "afc_rmse", "pid_rmse", "ratio", ...}], "goals"},
     "profile": {...}}

Each ``goals`` entry is {"name", "target", "measured", "met"}.
"""

import argparse
import datetime
import json
from pathlib import Path
import sys
import time

from benchmarks import machine
from benchmarks import report

# ROS last: the other parts fork worker processes, which is best done before rclpy starts.
PARTS = ('control', 'simulation', 'tracking', 'profile', 'startup', 'ros')
DEFAULT_OUT = Path(__file__).resolve().parent

FULL = {
    'control': {'n_calls': 20000, 'warmup': 2000},
    'simulation': {'duration': 60.0, 'lanes': 1000, 'batch_duration': 60.0, 'workers': (1, 2)},
    'ros': {'rates': (200.0, 500.0, 1000.0), 'executors': ('single', 'events'),
            'duration': 10.0, 'warmup': 2.0},
    'tracking': {'duration': 60.0, 'workers': 2},
    'profile': {'steps': 5000, 'duration': 5.0, 'lanes': 1000, 'batch_duration': 1.0},
    'startup': {'repeats': 3},
}
QUICK = {
    'control': {'n_calls': 300, 'warmup': 50},
    'simulation': {'duration': 0.3, 'lanes': 4, 'batch_duration': 0.3, 'workers': (1,),
                   'repeats': 1},
    'ros': {'rates': (200.0,), 'executors': ('single',), 'duration': 1.0, 'warmup': 0.3,
            'node_cost_calls': 50, 'settings': {'single': ({}, {'tick_mode': 'arrival'})}},
    'tracking': {'duration': 0.3, 'workers': 1},
    'profile': {'steps': 50, 'duration': 0.2, 'lanes': 4, 'batch_duration': 0.1},
    'startup': {'repeats': 1, 'variants': ('launcher',), 'targets': ('all',)},
}
KEYS = {'control': 'control_step', 'simulation': 'simulation', 'ros': 'ros_loop',
        'tracking': 'tracking', 'profile': 'profile', 'startup': 'startup'}


def run_part(part: str, sizes: dict, log=print):
    """Run one part with ``sizes`` (keyword arguments of its ``run``); return its dict."""
    t0 = time.perf_counter()
    if part == 'control':
        from benchmarks import control_step as mod
    elif part == 'simulation':
        from benchmarks import sim_speed as mod
    elif part == 'ros':
        from benchmarks import ros_loop as mod
    elif part == 'tracking':
        from benchmarks import tracking as mod
    elif part == 'startup':
        from benchmarks import startup as mod
    else:
        from benchmarks import profile as mod
    log(f'[bench] {part} ...', flush=True)
    out = mod.run(**sizes)
    log(f'[bench] {part} done in {time.perf_counter() - t0:.1f} s', flush=True)
    return out


def main(argv=None) -> int:
    """Entry point: ``python -m benchmarks.run``."""
    parser = argparse.ArgumentParser(description='Run the trms_afc benchmarks; write '
                                     'results.json and results.md.')
    parser.add_argument('--out', type=Path, default=DEFAULT_OUT,
                        help='output folder (default: the benchmarks/ folder)')
    parser.add_argument('--only', default=','.join(PARTS),
                        help=f'comma-separated parts among {",".join(PARTS)}')
    parser.add_argument('--quick', action='store_true',
                        help='tiny sizes (smoke test; the numbers mean nothing)')
    parser.add_argument('--batch-workers', default=None,
                        help='comma-separated process counts of the batch (default 1,2)')
    args = parser.parse_args(argv)
    parts = [p for p in args.only.split(',') if p]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        parser.error(f'unknown part(s) {unknown}; choose among {PARTS}')
    sizes = {k: dict(v) for k, v in (QUICK if args.quick else FULL).items()}
    if args.batch_workers:
        sizes['simulation']['workers'] = tuple(int(w) for w in args.batch_workers.split(','))
    started = datetime.datetime.now().astimezone().isoformat(timespec='seconds')
    doc = {'meta': {'command': ' '.join(['python -m benchmarks.run'] + list(
        sys.argv[1:] if argv is None else argv)), 'started': started, 'quick': args.quick,
        'parts': parts, 'machine': machine.describe(), 'source': machine.source_revision(),
        'load_average_start': machine.load_average()}}
    t0 = time.perf_counter()
    for part in parts:
        doc[KEYS[part]] = run_part(part, sizes[part])
    doc['meta']['wall_time_s'] = time.perf_counter() - t0
    doc['meta']['load_average_end'] = machine.load_average()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'results.json').write_text(json.dumps(doc, indent=2) + '\n')
    text = report.markdown(doc)
    (args.out / 'results.md').write_text(text)
    print(text)
    print(f'[bench] wrote {args.out / "results.json"} and {args.out / "results.md"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
