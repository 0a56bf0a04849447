"""Tests of trms_bringup: options, a single-process run, Ctrl-C forwarding, the recording."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from rosbags.rosbag2 import Reader

from trms_afc.tools import bringup
from trms_afc.tools import plot
from trms_afc.ros import recording


def test_overrides_are_checked_against_the_schema():
    args = bringup.parse_args(['--controller', 'pid', '--wind-speed', '2', '--yaw-kind',
                               'square', '--set', 'trms_driver:rate_hz=1000',
                               '--set', 'afc_controller:afc.pitch.lam=2.5'])
    changes = bringup.overrides(args)
    assert changes['afc_controller'] == {'controller': 'pid', 'afc.pitch.lam': 2.5}
    assert changes['trms_driver'] == {'wind.mean_speed': 2.0, 'rate_hz': 1000.0}
    assert changes['reference_generator'] == {'yaw.kind': 'square'}
    ros_args = bringup.ros_args('trms_driver', args, changes['trms_driver'])
    assert ros_args[:1] == ['--ros-args'] and '-p' in ros_args
    assert 'rate_hz:=1000.0' in ros_args


@pytest.mark.parametrize('option', ['trms_driver:rate_hz=1', 'afc_controller:afc.pitch.lam=-3',
                                    'nobody:x=1', 'trms_driver:rate_hz'])
def test_bad_overrides_are_refused(option):
    with pytest.raises((ValueError, KeyError)):
        bringup.overrides(bringup.parse_args(['--set', option]))


def test_the_discovery_profile_is_given_unless_the_user_names_one():
    env = {}
    profile = bringup.use_discovery_profile(env)
    assert profile.endswith('fastdds_discovery.xml') and os.path.isfile(profile)
    assert all(env[key] == profile for key in bringup.DDS_PROFILE_ENV)
    assert '<count>50</count>' in open(profile).read()
    mine = {'FASTRTPS_DEFAULT_PROFILES_FILE': '/somewhere/mine.xml'}
    assert bringup.use_discovery_profile(mine) == '/somewhere/mine.xml'
    assert mine == {'FASTRTPS_DEFAULT_PROFILES_FILE': '/somewhere/mine.xml'}


def test_tuned_gains_reach_the_controller_checked_by_the_schema(tmp_path):
    record = tmp_path / 'tuned.json'
    record.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': 3.5, 'ki': 50.0}}},
                                  'afc': {'gains': {'yaw': {'lam': 2.0}}}}))
    changes = bringup.overrides(bringup.parse_args(['--gains', str(record)]))
    assert changes['afc_controller'] == {'pid.pitch.kp': 3.5, 'pid.pitch.ki': 50.0,
                                         'afc.yaw.lam': 2.0}
    record.write_text(json.dumps({'pid': {'gains': {'pitch': {'kp': -1.0}}}}))
    with pytest.raises(ValueError, match='pid.pitch.kp = -1.0 is below its minimum'):
        bringup.overrides(bringup.parse_args(['--gains', str(record)]))
    record.write_text('[1, 2]')
    with pytest.raises(ValueError, match='not a trms_tune record'):
        bringup.overrides(bringup.parse_args(['--gains', str(record)]))


def test_namespace_and_params_file_reach_the_nodes(tmp_path):
    args = bringup.parse_args(['--namespace', 'rig2', '--params-file', str(tmp_path / 'p.yaml')])
    ros_args = bringup.ros_args('afc_controller', args, {})
    assert ros_args == ['--ros-args', '-r', '__ns:=/rig2', '--params-file',
                        str(tmp_path / 'p.yaml')]


def _bag_counts(bag, namespace):
    """Return ``{topic relative to namespace: message count}`` of a bag, read by rosbags."""
    with Reader(bag) as reader:
        return {t[len(namespace) + 1:]: info.msgcount for t, info in reader.topics.items()}


def test_single_process_run_reports_and_plots(ros_env, tmp_path, capsys):
    status = bringup.main(['--single-process', '--duration', '3', '--quiet', '--out',
                           str(tmp_path), '--namespace', ros_env.namespace, '--controller',
                           'pid', '--csv'])
    out = capsys.readouterr().out
    assert status == 0, out
    assert 'enable_wind: wind on' in out and '[bringup] pid: RMSE pitch' in out
    assert (tmp_path / 'trms_run.png').stat().st_size > 10000
    assert len((tmp_path / 'trms_run.csv').read_text().splitlines()) > 100
    # Every trms topic is in the bag; the final report is trms_plot's on that bag.
    counts = _bag_counts(tmp_path / 'bag', ros_env.namespace)
    assert set(counts) == {t.name for t in recording.TOPICS}
    # A stream, not a rate: one executor thread carries all four nodes here, and the bag of
    # a CI run on a slow 2-core machine held 200 joint states of 3 s at 500 Hz (the
    # benchmarks measure rates).
    assert counts['joint_states'] > 100 and counts['diagnostics'] >= 2, counts
    assert plot.main([str(tmp_path / 'bag'), '-o', str(tmp_path / 'again.png')]) == 0
    again = capsys.readouterr().out
    line = next(x for x in out.splitlines() if 'RMSE pitch' in x)
    assert line == '[bringup] ' + next(x for x in again.splitlines() if 'RMSE pitch' in x)
    assert plot.main([str(tmp_path / 'csv'), '-o', str(tmp_path / 'csv.png')]) == 0
    assert line.endswith(next(x for x in capsys.readouterr().out.splitlines()
                              if 'RMSE pitch' in x))


def test_ctrl_c_is_forwarded_and_every_child_stops_cleanly(ros_env, tmp_path):
    cmd = [sys.executable, '-m', 'trms_afc.tools.bringup', '--duration', '0',
           '--out', str(tmp_path), '--namespace', ros_env.namespace]
    proc = subprocess.Popen(cmd, env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines = []
    deadline = time.monotonic() + 40.0
    try:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith('t ') and ' s | pitch' in line and float(line.split()[1]) > 2.0:
                break
            assert time.monotonic() < deadline, ''.join(lines)
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = ''.join(lines) + rest
    assert proc.returncode == 0, out
    assert 'interrupted' in out and 'RMSE pitch' in out, out
    assert (tmp_path / 'trms_run.png').is_file()
    # The bag cut short by Ctrl-C opens, with the run's start and every loop topic in it.
    counts = _bag_counts(tmp_path / 'bag', ros_env.namespace)
    assert min(counts[t] for t in ('joint_states', 'voltage_command', 'reference')) > 100
    assert recording.RUN_START in recording.load(tmp_path / 'bag').info
    for node in bringup.NODES:
        log = (tmp_path / 'logs' / f'{node}.log').read_text()
        assert 'Traceback' not in log, log
    assert 'backend stopped at 0 V' in (tmp_path / 'logs' / 'trms_driver.log').read_text()
