"""
Smoke test of the benchmark suite (``python -m benchmarks.run``) at tiny sizes.

It runs every part once, end to end, into a temporary folder and checks the structure of
``results.json`` and ``results.md``; it asserts no timing (the numbers of a quick run mean
nothing, and this machine is shared).
"""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from benchmarks import compare  # noqa: E402  (after the path fix-up above)
from benchmarks import lane_cost  # noqa: E402
from benchmarks import machine  # noqa: E402
from benchmarks import report  # noqa: E402
from benchmarks import ros_loop  # noqa: E402
from benchmarks import run as bench_run  # noqa: E402


def _check_goals(section):
    assert section['goals'], section
    for goal in section['goals']:
        assert set(goal) == {'name', 'target', 'measured', 'met'}
        assert isinstance(goal['met'], bool)


@pytest.fixture(scope='module')
def quick_results(tmp_path_factory):
    out = tmp_path_factory.mktemp('bench')
    assert bench_run.main(['--quick', '--out', str(out)]) == 0
    return json.loads((out / 'results.json').read_text()), (out / 'results.md').read_text()


def test_meta_names_the_machine(quick_results):
    doc, md = quick_results
    meta = doc['meta']
    assert meta['quick'] is True
    assert set(meta['parts']) == set(bench_run.PARTS)
    m = meta['machine']
    assert m['cpu_model'] and m['logical_cores'] >= 1
    for name in ('python', 'numpy', 'control', 'simple-pid'):
        assert m['versions'][name] not in ('', 'not installed'), name
    assert m['cpu_model'] in md and m['versions']['numpy'] in md


@pytest.mark.skipif(shutil.which('git') is None or not (REPO / '.git').exists(),
                    reason='the checkout has no git history to name a commit from')
def test_meta_names_the_commit(quick_results):
    doc, md = quick_results
    head = subprocess.run(['git', '-C', str(REPO), 'rev-parse', '--short', 'HEAD'],
                          capture_output=True, text=True, check=True).stdout.strip()
    assert doc['meta']['source']['commit'] == head
    assert isinstance(doc['meta']['source']['modified'], bool)
    assert f'at commit {head}' in md


def test_report_says_where_the_commit_is_unknown():
    assert report._source({}) == ''        # a results.json from before the field
    assert report._source({'source': None}) == 'outside a git checkout'
    assert report._source({'source': {'commit': 'abc1234', 'modified': True}}) == \
        'at commit abc1234 with local changes'


def test_source_revision_outside_a_checkout(tmp_path, monkeypatch):
    monkeypatch.setattr(machine, 'REPO', tmp_path)
    assert machine.source_revision() is None


def test_latency_counts_what_reached_the_probe_late():
    ms = 1_000_000
    # Joint states 1 ms apart (stamp, source time, received), delivered in 0.1 ms; each
    # command 0.3 ms after one (source time, received), the fourth received 9 ms late.
    stamps = np.arange(6) * ms
    joint_states = np.stack([stamps, stamps + ms // 20, stamps + ms // 20 + ms // 10], axis=1)
    sent = stamps[1:] + 3 * ms // 10
    received = sent + ms // 10
    received[3] += 9 * ms
    stats = ros_loop.latency_stats(joint_states, np.stack([sent, received], axis=1))
    assert stats['joint_state_delivery_ms']['late_over_5ms'] == 0
    assert stats['command_delivery_ms']['late_over_5ms'] == 1
    assert stats['command_delivery_ms']['median'] == pytest.approx(0.1)
    assert stats['max'] == pytest.approx(9.4)        # the late command's latency has the stall
    row = {'rate_hz': 1000.0, 'executor': 'events', 'settings': {'tick_mode': 'arrival'},
           'latency_ms': stats}
    text = ' '.join(report._probe_late([row, dict(row, latency_ms={'samples': 0})]))
    assert '1000 Hz events, tick_mode arrival: 0 joint states, 1 commands' in text
    assert report._probe_late([dict(row, latency_ms={'samples': 0})]) == []


def test_control_step_rows(quick_results):
    cs = quick_results[0]['control_step']
    for row in ('afc', 'afc_one_axis', 'pid', 'simple_pid', 'timer_overhead'):
        stats = cs['rows'][row]
        assert stats['n'] == cs['calls']
        assert 0.0 < stats['median'] <= stats['p99'] <= stats['max']
    assert cs['afc_over_simple_pid'] > 0.0
    _check_goals(cs)


def test_simulation_parts(quick_results):
    sim = quick_results[0]['simulation']
    for kind in ('afc', 'pid'):
        row = sim['single']['rows'][kind]
        assert row['wall_s'] > 0.0 and row['real_time_factor'] > 0.0
    ol = sim['open_loop']
    assert ol['agree'] is True
    assert ol['max_abs_difference_rad']['pitch'] <= ol['tolerance_rad']
    assert ol['speedup_ours_over_python_control'] > 0.0
    (batch,) = sim['batch']
    assert batch['lanes'] == 4 and batch['all_finite'] is True
    assert batch['aggregate_real_time_factor'] > 0.0
    _check_goals(sim)


def test_ros_loop_row(quick_results):
    ros = quick_results[0]['ros_loop']
    row, arrival = ros['rows']
    assert 'error' not in row, row
    assert row['rate_hz'] == 200.0 and row['executor'] == 'single'
    assert (row['settings'], arrival['settings']) == ({}, {'tick_mode': 'arrival'})
    # The controller stepping on arrival closed the loop too, compared with the same floor.
    assert 'error' not in arrival, arrival
    assert arrival['latency_ms']['samples'] > 0 and arrival['controller']['samples'] > 10
    assert arrival['floor'] == row['floor'] and set(arrival['vs_floor']) == set(row['vs_floor'])
    assert '| 200 Hz | single, tick_mode arrival |' in quick_results[1]
    assert row['driver']['samples'] > 10 and row['controller']['samples'] > 10
    assert row['driver']['achieved_rate_hz'] > 0.0
    assert row['latency_ms']['samples'] > 0 and row['latency_ms']['median'] > 0.0
    assert set(row['cpu_percent']) == {'trms_driver', 'afc_controller', 'reference_generator'}
    assert row['exit_codes'] == {name: 0 for name in row['exit_codes']}
    assert 'Latency' in ros['method']
    floor = row['floor']
    assert 'error' not in floor, floor
    assert floor['timer']['samples'] > 10 and floor['latency_ms']['n'] > 0
    assert set(row['vs_floor']) == {'outside_0_5ms', 'skipped_ticks', 'longest_stall',
                                    'latency_p50', 'latency_p99', 'cpu_busiest'}
    assert all(v > 0.0 for v in row['vs_floor'].values())
    cost = ros['node_cost']
    assert 'error' not in cost, cost
    assert cost['controller_commands'] > cost['calls']     # every timed tick commanded
    for name in ('driver_tick', 'controller_joint_state', 'controller_tick'):
        assert cost[name]['median'] > 0.0


def test_startup_row(quick_results):
    st = quick_results[0]['startup']
    entry = st['variants']['launcher']
    assert 'error' not in entry, entry
    warm = entry['summary']['all']['warm']
    assert warm['failed'] == 0
    assert 0.0 < warm['first_s']['joint_states']['median'] < 30.0
    assert 0.0 < warm['first_s']['voltage_command']['median'] < 30.0
    _check_goals(st)


def test_tracking_rows(quick_results):
    tr = quick_results[0]['tracking']
    assert [r['scenario'] for r in tr['rows']] == ['test4_step_wind', 'test4_sine_wind',
                                                   'test4_triangle_wind']
    for r in tr['rows']:
        assert r['ratio'] == pytest.approx(r['afc_rmse'] / r['pid_rmse'])
    _check_goals(tr)


def test_markdown_has_every_section_and_flags_misses(quick_results):
    doc, md = quick_results
    for heading in ('## Goals', '## Control-step cost', '## Simulation speed',
                    '## ROS 2 loop', '### The bare-rclpy floor', '## Start-up', '## Tracking',
                    '## Where the time goes', '## What limits the missed goals'):
        assert heading in md, heading
    goals = [g for key in ('control_step', 'simulation', 'tracking', 'startup')
             for g in doc[key]['goals']]
    assert md.count('**MISSED**') == sum(not g['met'] for g in goals + doc['ros_loop']['goals'])
    assert doc['profile']['afc_step'] and doc['profile']['batch_afc']


def test_the_robustness_benchmark_runs(tmp_path, ros_env):
    out = tmp_path / 'robustness.json'
    done = subprocess.run([sys.executable, '-m', 'benchmarks.robustness', '--seconds', '1',
                           '--out', str(out)], cwd=REPO, env=dict(os.environ),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    doc = json.loads(out.read_text())
    assert [row['what'] for row in doc['driver']][1:7] == [
        'commands at 2000/s', 'commands at 10000/s', 'commands at 30000/s', 'commands',
        'services', 'parameters']
    assert doc['driver'][-1]['refused'] and 'steady clock' in doc['driver'][-1]['reason']
    assert doc['bad_applied_voltages'] == 0 and doc['driver_alive_to_the_end']
    assert '| what was sent (from another process) | sent | joint_states during (by stamp) |' \
        in done.stdout


def test_ros_loop_measures_one_configuration(capsys):
    assert ros_loop.main(['--rate', '200', '--executor', 'single', '--duration', '1',
                          '--set', 'tick_mode=arrival']) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith('200 Hz, single, tick_mode arrival: driver periods within')
    with pytest.raises(SystemExit):
        ros_loop.main(['--set', 'rate_hz=5'])     # not a setting the benchmark knows
    assert 'one of' in capsys.readouterr().err


def test_lane_cost_times_the_compiled_loop_by_lane_count(capsys):
    assert lane_cost.main(['--lanes', '1,3', '--duration', '0.2']) == 0
    out = capsys.readouterr().out
    assert '| AFC | 3 |' in out and '| PID | 1 |' in out
    result = lane_cost.run((2,), 0.2, ('pid',))
    (row,) = result['rows']
    assert row['lanes'] == 2 and row['controller'] == 'pid'
    # The compiled loop is a part of the batch's time, never more.
    assert 0.0 < row['kernel_ns_per_lane_ms'] <= row['ns_per_lane_ms']
    with pytest.raises(SystemExit):
        lane_cost.main(['--lanes', '0'])
    assert 'every count must be >= 1' in capsys.readouterr().err


def test_compare_lines_up_the_figures_both_runs_have(quick_results, tmp_path, capsys):
    doc = quick_results[0]
    older = json.loads(json.dumps(doc))
    del older['startup']                            # an older suite had no start-up part
    older['control_step']['rows']['afc']['median'] *= 10.0
    older['ros_loop']['rows'] = []                  # and no ROS rows either, say
    text = compare.table(older, doc)
    assert '| AFC step, both axes, median | us |' in text
    row = next(line for line in text.splitlines() if line.startswith('| AFC step, both'))
    assert row.endswith('| 0.10 (better) |')
    assert 'latency' not in text                    # left out: the older run lacks them
    (tmp_path / 'a.json').write_text(json.dumps(older))
    (tmp_path / 'b.json').write_text('{"no": "meta"}')
    with pytest.raises(SystemExit):
        compare.main([str(tmp_path / 'a.json'), str(tmp_path / 'b.json')])
    assert 'not a benchmarks.run results.json' in capsys.readouterr().err
