"""Render results.json as the Markdown page the README shows (``results.md``)."""

from typing import Dict
from typing import List

from benchmarks.ros_loop import config_label

# What limits a goal when it is missed, and what would move it (see the profile section).
LIMITS = {
    'AFC step / simple-pid step': (
        'The AFC and PID steps are compiled (numba); the work of an AFC step is about 0.3 '
        'us per axis, the rest is the call into numba, whose dispatcher checks the type of '
        'every argument (the empty compiled functions of the control-step table). One rig '
        'steps both axes in one call of 11 arguments (afc_pair: nine floats and one buffer '
        'per axis holding its states, gains and terms). simple-pid is about 0.7 us of '
        'scalar Python per axis. This virtual machine varies by tens of per cent between '
        'runs.'),
    'PID step / simple-pid step': (
        'As for the AFC: one call (pid_pair) for both axes, whose dispatch costs about as '
        'much as the work.'),
    'single': (
        'A 60 s run is one compiled kernel (simulation.loop.run_steps) plus, per segment of '
        '3 s, the wind, references and noise; about 1.4 us per plant step with the AFC. This '
        'virtual machine varies by tens of per cent from run to run (the range is in the '
        'row); the median of 5 is judged.'),
    'open loop: ours faster': (
        'Ours is one kernel call (plant.integrate, about 0.16 us per RK4 step); '
        'python-control calls the plant through Python at every solver evaluation. The ratio '
        'moves with the speed of this virtual machine between the two timings.'),
    'batch': (
        'The batch is one compiled loop over the lanes (simulation.loop.run_steps), scalar '
        'code per lane: about 0.3 us per 1 ms RK4 plant step (4 derivatives, a sincos in '
        'each; the open-loop row) and 0.6-0.9 us per lane and simulated ms in all with the '
        'AFC (10 exp, a tanh and a pow per axis step), flat from 10 to 1000 lanes, so '
        'arithmetic, not memory (python -m benchmarks.lane_cost). The numpy code before the '
        "kernels ran the lanes as arrays through numpy's SIMD exp, sin and cos, and was "
        'faster on one core (README, Benchmarks: before and after). 20 000x would need 50 '
        'ns per lane and simulated ms; only SIMD over the lanes inside the kernel (a vector '
        'math library, whose results would no longer equal the one-rig path and the '
        'interpreted source bit for bit) or more cores would move it.'),
    'ros': (
        'The bare-rclpy floor measured in the same run is itself below the periods goal at '
        'every rate (its timer column in the floor table): on this 2-core machine, rclpy '
        'executors and Fast DDS leave little room. Ours adds to the floor: the controller '
        'ticks phase_lead (0.2 '
        'ms) after a joint state arrives, on its own timer, so its latency is that of the '
        'floor plus that lead and one step (stepping on arrival, tick_mode arrival, removes '
        'the lead: its rows); the driver also runs the plant, the safety rules '
        'and its diagnostics, in a loop thread that the executor and the middleware '
        'threads of its process can delay (loop_priority 10, SCHED_FIFO: its rows; the loop '
        'takes voltage_command itself, so the executor does not wake for each). The '
        'events executor is the better one here; composing the '
        'nodes in one process or C++ nodes would move the rest.'),
    'start-up': (
        'Each process imports rclpy, numpy and numba (about 0.4 s) and loads numba at its '
        'first kernel call (about 0.15 s, then about 10 ms per kernel from the cache); the '
        'rest is DDS discovery between three processes that start at once, which with Fast '
        'DDS defaults can wait for a periodic announcement (see the discovery variants).'),
    'tracking': (
        'The ratio is set by the tuned gains and the rig authority under wind '
        '(docs/tuning.md).'),
}


SECTIONS = ('control_step', 'simulation', 'ros_loop', 'startup', 'tracking')


def _fmt(v, digits: int = 2) -> str:
    if v is None:
        return ''
    if isinstance(v, float):
        return f'{v:.{digits}f}'
    return str(v)


def _machine(doc: Dict[str, object]) -> List[str]:
    m = doc['meta']['machine']
    v = m['versions']
    load = doc['meta'].get('load_average_start') or []
    load_end = doc['meta'].get('load_average_end') or []
    return [
        f'Machine: {m["cpu_model"]}, {m["logical_cores"]} logical cores '
        f'({m["usable_cores"]} usable), {m["platform"]}; {m["python_implementation"]} '
        f'{v["python"]}, numpy {v["numpy"]}, scipy {v["scipy"]}, python-control '
        f'{v["control"]}, simple-pid {v["simple-pid"]}, rclpy {v["rclpy"]}.',
        '',
        f'Run: `{doc["meta"]["command"]}` {_source(doc["meta"])} on {doc["meta"]["started"]}, '
        f'{doc["meta"]["wall_time_s"]:.0f} s in all; load average (1/5/15 min) '
        f'{" / ".join(str(x) for x in load)} at the start, '
        f'{" / ".join(str(x) for x in load_end)} at the end'
        f'{"; QUICK (smoke-test) sizes, not benchmark numbers" if doc["meta"]["quick"] else ""}.',
    ]


def _source(meta) -> str:
    """Say which commit ran (older results.json have no ``source``)."""
    if 'source' not in meta:
        return ''
    source = meta['source']
    if source is None:
        return 'outside a git checkout'
    changes = ' with local changes' if source['modified'] else ''
    return f'at commit {source["commit"]}{changes}'


def _goals(doc) -> List[str]:
    lines = ['| benchmark | goal | measured | met |', '|---|---|---|---|']
    for section in SECTIONS:
        for g in (doc.get(section) or {}).get('goals', []):
            lines.append(f'| {g["name"]} | {g["target"]} | {g["measured"]} | '
                         f'{"yes" if g["met"] else "**MISSED**"} |')
    return lines


def _control(cs) -> List[str]:
    names = (('afc', 'AFC, `afc.AfcTwoAxisController.step` (both axes)'),
             ('afc_one_axis', 'AFC, one axis (`AfcAxis.step`)'),
             ('pid', 'PID, `pid.PidTwoAxisController.step` (both axes)'),
             ('simple_pid', 'simple-pid, two `PID.__call__` (both axes)'),
             ('timer_overhead', 'timer overhead (empty call)'),
             ('empty_kernel_14_args', "empty compiled function, an axis' 14 arguments "
                                      'one by one'),
             ('empty_kernel_11_args', 'empty compiled function, the 11 arguments of '
                                      '`afc_pair`'))
    lines = [f'{cs["calls"]} timed calls after {cs["warmup"]} warm-up calls, dt = '
             f'{cs["dt"] * 1e3:g} ms; microseconds per call.', '',
             '| controller | median | p99 | p99.9 | max |', '|---|---|---|---|---|']
    for key, label in names:
        r = cs['rows'].get(key)
        if r is None:        # a results.json from before the row existed
            continue
        lines.append(f'| {label} | {r["median"]:.2f} | {r["p99"]:.2f} | {r["p99_9"]:.2f} | '
                     f'{r["max"]:.1f} |')
    lines += ['', f'AFC / simple-pid: {cs["afc_over_simple_pid"]:.1f}x; PID / simple-pid: '
              f'{cs["pid_over_simple_pid"]:.1f}x (medians).']
    return lines


def _simulation(sim) -> List[str]:
    s = sim['single']
    ol = sim['open_loop']
    lines = ['| run | wall [s] | CPU [s] | real-time factor | on CPU time |',
             '|---|---|---|---|---|']
    for kind in ('afc', 'pid'):
        r = s['rows'][kind]
        lines.append(f'| {s["duration_s"]:g} s closed loop, {kind.upper()} ({s["scenario"]}, '
                     f'plant 1 ms, control {s["control_period"] * 1e3:g} ms) | '
                     f'{r["wall_s"]:.2f} | {r["cpu_s"]:.2f} | {r["real_time_factor"]:.1f}x | '
                     f'{s["duration_s"] / r["cpu_s"]:.1f}x |')
    for key, label in (('ours', 'ours'), ('python_control', 'python-control')):
        r = ol[key]
        lines.append(f'| {ol["duration_s"]:g} s open loop, {label}: {r["method"]} | '
                     f'{r["wall_s"]:.2f} | {r["cpu_s"]:.2f} | {r["real_time_factor"]:.1f}x | '
                     f'{ol["duration_s"] / r["cpu_s"]:.1f}x |')
    for b in sim['batch']:
        lines.append(f'| batch: {b["lanes"]} variants x {b["duration_s"]:g} s, AFC, '
                     f'{b["workers"]} process{"es" if b["workers"] > 1 else ""} | '
                     f'{b["wall_s"]:.1f} | {b["cpu_s"]:.1f} | '
                     f'{b["aggregate_real_time_factor"]:.0f}x aggregate | '
                     f'{b["idle_estimate_real_time_factor"]:.0f}x |')
    d = ol['max_abs_difference_rad']
    lines += ['', '"On CPU time": simulated seconds per CPU second (for a batch over several '
              'processes, per CPU second of one process): what the wall figure would be on an '
              'otherwise idle machine; the goals use the wall figures.', '',
              f'Open loop: python-control takes {ol["speedup_ours_over_python_control"]:.1f}x '
              f'the wall time of our RK4; the trajectories differ by at most '
              f'{d["pitch"]:.1e} rad (pitch) and {d["yaw"]:.1e} rad (yaw) over '
              f'{ol["samples"]} samples (tolerance {ol["tolerance_rad"]:g} rad: '
              f'{"agree" if ol["agree"] else "DISAGREE"}).']
    if sim['batch']:
        b = sim['batch'][0]
        lines.append(f'Batch variants: seeds 1000..{999 + b["lanes"]}, '
                     f'{", ".join(b["scaled_parameters"])} scaled in [0.9, 1.1]; RMSE '
                     f'{b["rmse"]["min"]:.4f}-{b["rmse"]["max"]:.4f} rad '
                     f'(median {b["rmse"]["median"]:.4f}), all finite: {b["all_finite"]}.')
    return lines


def _node_cost(cost) -> List[str]:
    """Say how much of a node's tick is our own Python (``benchmarks/node_cost.py``)."""
    if not cost:
        return []
    if 'error' in cost:
        return ['', f'Our own Python per tick: not measured ({cost["error"]}).']
    driver = cost['driver_tick']['median']
    controller = cost['controller_joint_state']['median'] + cost['controller_tick']['median']
    calls = cost['calls']
    return ['', f'Our own Python per tick, without the executor (`benchmarks/node_cost.py`, '
            f"{calls} calls, medians): the driver's tick {driver:.1f} us, the controller's "
            f'joint-state callback and tick {controller:.1f} us; at 1 kHz that is '
            f'{driver / 10:.1f} % and {controller / 10:.1f} % of a core. The rest of the CPU '
            "above is rclpy's and Fast DDS's."]


def _probe_late(rows) -> List[str]:
    """Name the rows whose messages reached the probe over 5 ms late (its stalls, in latency)."""
    late = []
    for r in rows:
        lat = r.get('latency_ms') or {}
        js = (lat.get('joint_state_delivery_ms') or {}).get('late_over_5ms', 0)
        cmd = (lat.get('command_delivery_ms') or {}).get('late_over_5ms', 0)
        if js or cmd:
            late.append(f'{r["rate_hz"]:g} Hz {config_label(r)}: {js} joint states, '
                        f'{cmd} commands')
    if not late:
        return []
    return ['', 'Delivered to the probe over 5 ms late (the probe stalled; the latency of those '
            'commands contains the stall, the periods do not): ' + '; '.join(late) + '.']


def _ros(ros) -> List[str]:
    lines = ['| rate | executor | driver rate [Hz] | driver period error p50 / p99 / max [ms] '
             '| within +/-0.5 ms | skipped ticks | controller rate [Hz] | controller period '
             'error p99 [ms] | latency p50 / p99 [ms] | CPU driver / controller / reference '
             '[% of a core] |', '|---|---|---|---|---|---|---|---|---|---|']
    for r in ros['rows']:
        if 'error' in r:
            lines.append(f'| {r["rate_hz"]:g} Hz | {config_label(r)} | {r["error"]} |||||||| ')
            continue
        d, c, lat, cpu = r['driver'], r['controller'], r['latency_ms'], r['cpu_percent']
        if 'period_error_ms' not in d or 'period_error_ms' not in c or 'median' not in lat:
            lines.append(f'| {r["rate_hz"]:g} Hz | {config_label(r)} | no samples (driver '
                         f'{d.get("samples", 0)}, controller {c.get("samples", 0)}) |||||||| ')
            continue
        pe = d['period_error_ms']
        lines.append(
            f'| {r["rate_hz"]:g} Hz | {config_label(r)} | {d["achieved_rate_hz"]:.1f} | '
            f'{pe["p50"]:.3f} / {pe["p99"]:.3f} / {pe["max"]:.2f} | '
            f'{100 * d["within_0_5ms"]:.2f} % | {d["skipped_ticks"]} | '
            f'{c["achieved_rate_hz"]:.1f} | {c["period_error_ms"]["p99"]:.3f} | '
            f'{lat["median"]:.3f} / {lat["p99"]:.3f} | {cpu["trms_driver"]:.0f} / '
            f'{cpu["afc_controller"]:.0f} / {cpu["reference_generator"]:.0f} |')
    lines += _probe_late(ros['rows'])
    lines += _node_cost(ros.get('node_cost'))
    lines += ['', f'Each row: {ros["rows"][0]["duration_s"]:g} s measured after a warm-up. '
              'Method (from `benchmarks/ros_loop.py`):', '']
    lines += ['> ' + line if line else '>' for line in ros['method'].splitlines()]
    floors = [r for r in ros['rows'] if r.get('floor')]
    if floors:
        lines += ['', '### The bare-rclpy floor, same run', '',
                  'Right after each row above, three bare processes at the same rate and '
                  'executor (`benchmarks/ros_floor.py`): a timer node, and a publisher whose '
                  'JointState a relay answers in its callback. Ours / floor: > 1 is worse '
                  'than rclpy itself.', '',
                  '| rate | executor | timer within +/-0.5 ms | timer skipped ticks | '
                  'timer longest period [ms] | relay latency p50 / p99 [ms] | round trip p50 '
                  '/ p99 [ms] | busiest CPU [% of a core] | ours / floor |',
                  '|---|---|---|---|---|---|---|---|---|']
        for r in floors:
            f = r['floor']
            if 'error' in f:
                lines.append(f'| {r["rate_hz"]:g} Hz | {config_label(r)} | {f["error"]} '
                             '|||||||')
                continue
            t, lat, rt = f['timer'], f['latency_ms'], f['round_trip_ms']
            ratios = ', '.join(f'{k} {v:.1f}x' for k, v in r.get('vs_floor', {}).items())
            lines.append(
                f'| {r["rate_hz"]:g} Hz | {config_label(r)} | {100 * t["within_0_5ms"]:.2f} % | '
                f'{t["skipped_ticks"]} | {t["longest_period_ms"]:.2f} | '
                f'{lat["median"]:.3f} / {lat["p99"]:.3f} | {rt["median"]:.3f} / '
                f'{rt["p99"]:.3f} | {f["busiest_cpu_percent"]:.0f} | {ratios} |')
    return lines


def _startup(st) -> List[str]:
    lines = ['Process start to the first message, median over the starts (best, worst) '
             '[s]; *up*: the first log line of each node (its constructor done).', '',
             '| discovery | nodes | phase | first joint state | first reference | first command '
             '| up |', '|---|---|---|---|---|---|---|']
    for variant, entry in st['variants'].items():
        if 'error' in entry:
            lines.append(f'| {variant} | {entry["error"][:200]} ||||||')
            continue
        for target, phases in entry['summary'].items():
            for phase, e in phases.items():
                cells = []
                for topic in ('joint_states', 'reference', 'voltage_command'):
                    v = e['first_s'].get(topic)
                    cells.append(f'{v["median"]:.2f} ({v["best"]:.2f}, {v["worst"]:.2f})'
                                 if v else '')
                up = ', '.join(f'{k} {v["median"]:.2f}' for k, v in e['node_up_s'].items())
                lines.append(f'| {variant} | {target} | {phase} | ' + ' | '.join(cells)
                             + f' | {up} |')
    lines += ['', 'Method (from `benchmarks/startup.py`):', '']
    lines += ['> ' + line if line else '>' for line in st['method'].splitlines()]
    return lines


def _tracking(tr) -> List[str]:
    lines = [f'{tr["duration_s"]:g} s per run, {tr["sensing"]} sensing; RMSE of the '
             'Euclidean error against the raw reference [rad] (AFC/PID against the shaped '
             'reference beside).', '',
             '| scenario | AFC RMSE | PID RMSE | AFC/PID | AFC/PID shaped | paper AFC | '
             'paper PID | paper AFC/PID |', '|---|---|---|---|---|---|---|---|']
    for r in tr['rows']:
        paper = (f'{r["paper_afc"]:.4f} | {r["paper_pid"]:.4f} | '
                 f'{r["paper_afc"] / r["paper_pid"]:.2f}' if r['paper_afc'] else ' | | ')
        lines.append(f'| {r["scenario"]} | {r["afc_rmse_raw"]:.4f} | {r["pid_rmse_raw"]:.4f} | '
                     f'{r["ratio_raw"]:.2f} | {r["ratio"]:.2f} | {paper} |')
    return lines


def _profile(prof) -> List[str]:
    lines = [f'cProfile, own time per function ({prof["note"]}).', '']
    for key, label in (('afc_step', 'AFC control steps'), ('single_run_afc', 'single AFC run'),
                       ('batch_afc', 'batch of AFC variants')):
        lines += [f'**{label}:** ' + '; '.join(
            f'`{r["function"]}` {100 * r["own_share"]:.0f} %' for r in prof[key][:6]), '']
    return lines


def _limits(doc) -> List[str]:
    out = []
    for section in SECTIONS:
        for g in (doc.get(section) or {}).get('goals', []):
            if g['met']:
                continue
            key = next((k for k in LIMITS if g['name'].startswith(k)), None)
            if key is None:
                key = {'simulation': 'batch', 'ros_loop': 'ros', 'startup': 'start-up',
                       'tracking': 'tracking'}.get(section)
            text = LIMITS.get(key, '')
            if text and text not in (t for _, t in out):
                out.append((g['name'], text))
    if not out:
        return ['Every goal is met.']
    return [f'- **{name}**: {text}' for name, text in out]


def markdown(doc: Dict[str, object]) -> str:
    """Return the whole results.md."""
    lines = ['# trms_afc benchmarks', ''] + _machine(doc) + ['', '## Goals', ''] + _goals(doc)
    if doc.get('control_step'):
        lines += ['', '## Control-step cost', ''] + _control(doc['control_step'])
    if doc.get('simulation'):
        lines += ['', '## Simulation speed', ''] + _simulation(doc['simulation'])
    if doc.get('ros_loop'):
        lines += ['', '## ROS 2 loop (three processes)', ''] + _ros(doc['ros_loop'])
    if doc.get('startup'):
        lines += ['', '## Start-up', ''] + _startup(doc['startup'])
    if doc.get('tracking'):
        lines += ['', '## Tracking: Table III under wind', ''] + _tracking(doc['tracking'])
    if doc.get('profile'):
        lines += ['', '## Where the time goes', ''] + _profile(doc['profile'])
    lines += ['', '## What limits the missed goals', ''] + _limits(doc)
    return '\n'.join(lines) + '\n'
