"""
What one lane of the batch costs, by lane count and controller.

Runs ``simulate_batch`` on the benchmark scenario (``sim_speed.scenario``, the variants of
``sim_speed.variants``) with 1, 10, 100 and 1000 lanes and reports nanoseconds per lane
and simulated millisecond: in all, and inside the compiled closed loop
(``simulation.loop.run_steps``, timed by cProfile, which sees one call per segment and so
adds nothing measurable to it). A cost that stays flat as the lanes grow is arithmetic, not
memory; the PID's row is the plant, the sensing and the log with a near-free controller,
the AFC's minus the PID's is what the AFC's two axes cost. Not part of ``benchmarks.run``:
it answers why the batch goal is missed (its "What limits" text), and takes about a minute.
"""

import argparse
import cProfile
import json
import pstats
import sys
import time
from typing import Dict
from typing import List
from typing import Sequence

from benchmarks import sim_speed
from trms_afc.simulation.closed_loop import simulate_batch


def _in_kernel(profile: cProfile.Profile) -> float:
    """Return the seconds spent in ``run_steps`` (the compiled loop) in ``profile``."""
    stats = pstats.Stats(profile).stats
    return sum(v[3] for k, v in stats.items() if k[2] == 'run_steps')


def measure(kind: str, lanes: int, duration: float) -> Dict[str, float]:
    """Time one batch of ``lanes`` for ``duration`` [s] with controller ``kind``."""
    seeds, scales = sim_speed.variants(lanes)
    simulate_batch(sim_speed.scenario(0.1), kind, seeds[:1], scales[:1])   # load kernels
    profile = cProfile.Profile()
    t0 = time.perf_counter()
    profile.enable()
    simulate_batch(sim_speed.scenario(duration), kind, seeds, scales)
    profile.disable()
    wall = time.perf_counter() - t0
    lane_ms = lanes * duration * 1e3
    return {'controller': kind, 'lanes': lanes, 'duration_s': duration, 'wall_s': wall,
            'ns_per_lane_ms': wall / lane_ms * 1e9,
            'kernel_ns_per_lane_ms': _in_kernel(profile) / lane_ms * 1e9,
            'aggregate_real_time_factor': lanes * duration / wall}


def run(lanes: Sequence[int] = (1, 10, 100, 1000), duration: float = 10.0,
        kinds: Sequence[str] = ('afc', 'pid')) -> Dict[str, object]:
    """Measure every (controller, lane count); return the rows."""
    rows: List[Dict[str, float]] = [measure(kind, n, duration) for kind in kinds for n in lanes]
    return {'scenario': sim_speed.SCENARIO, 'rows': rows}


def markdown(result: Dict[str, object]) -> str:
    """Return the rows as a Markdown table."""
    lines = [f'Batch cost per lane, {result["scenario"]} (`python -m benchmarks.lane_cost`):',
             '', '| controller | lanes | ns per lane and simulated ms | of which in run_steps '
             '| aggregate real-time factor |', '|---|---|---|---|---|']
    for r in result['rows']:
        lines.append(f'| {r["controller"].upper()} | {r["lanes"]} | {r["ns_per_lane_ms"]:.0f} '
                     f'| {r["kernel_ns_per_lane_ms"]:.0f} '
                     f'| {r["aggregate_real_time_factor"]:.0f}x |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    """Entry point: ``python -m benchmarks.lane_cost [--lanes 1,10,100,1000] [--json]``."""
    parser = argparse.ArgumentParser(description='Batch cost per lane by lane count.')
    parser.add_argument('--lanes', default='1,10,100,1000',
                        help='comma-separated lane counts (default 1,10,100,1000)')
    parser.add_argument('--duration', type=float, default=10.0,
                        help='simulated seconds per batch (default 10)')
    parser.add_argument('--json', action='store_true', help='print JSON, not Markdown')
    args = parser.parse_args(argv)
    try:
        lanes = [int(n) for n in args.lanes.split(',') if n]
    except ValueError:
        parser.error(f'--lanes: expected comma-separated integers, got {args.lanes!r}')
    if not lanes or min(lanes) < 1:
        parser.error(f'--lanes: every count must be >= 1, got {args.lanes!r}')
    if not args.duration > 0.0:
        parser.error(f'--duration must be > 0 s, got {args.duration}')
    result = run(lanes, args.duration)
    sys.stdout.write(json.dumps(result, indent=2) + '\n' if args.json else markdown(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
