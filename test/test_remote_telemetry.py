"""
Remote telemetry across two hosts: the rig in one network namespace, a watcher in another.

Two network namespaces joined by a veth pair are two hosts with their own network stacks
(Fast DDS gives each its own host id, so nothing goes through shared memory; UDPv4 is
forced anyway). The rig runs there under ``trms_bringup --single-process --discovery
subnet``; ``remote_probe.py`` runs in the other namespace with ROS's default discovery. It
must receive joint states (with the applied voltages), references, wind and diagnostics at
their rates, and its ``~/enable_wind`` calls must work; with LOCALHOST discovery it must see
nothing. Needs root and ``ip netns``; skipped with the reason where they are missing. Only
addresses inside the namespaces it creates are used, and they are removed afterwards.
"""

import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import pytest

from trms_afc.schema import common
from trms_afc.schema import driver_parameters
from trms_afc.schema import reference_parameters

HERE = Path(__file__).resolve().parent
PROBE = HERE / 'remote_probe.py'
WAIT_S = 25.0        # [s] for the rig's first joint state (start-up and discovery)
WINDOW_S = 5.0       # [s] counted
NEGATIVE_WAIT_S = 7.0  # longer than Fast DDS's worst late-joiner match (about 3.7 s)


def _ip(*args) -> subprocess.CompletedProcess:
    return subprocess.run(['ip', *args], capture_output=True, text=True)


def _netns_reason() -> str:
    """Return why namespaces cannot be made here ('' if they can)."""
    if shutil.which('ip') is None:
        return 'the ip command (iproute2) is missing'
    if os.geteuid() != 0:
        return 'network namespaces need root'
    probe = f'trms_probe{os.getpid()}'
    made = _ip('netns', 'add', probe)
    if made.returncode != 0:
        return f'ip netns add failed: {made.stderr.strip()}'
    _ip('netns', 'del', probe)
    return ''


@pytest.fixture
def hosts():
    """Yield two network namespaces (names) joined by a veth pair; remove them after."""
    reason = _netns_reason()
    if reason:
        pytest.skip(f'cannot create network namespaces: {reason}')
    tag = os.getpid() % 100000
    a, b = f'trmsA{tag}', f'trmsB{tag}'
    subnet = f'10.231.{tag % 250}'
    try:
        for cmd in (('netns', 'add', a), ('netns', 'add', b),
                    ('link', 'add', f'va{tag}', 'type', 'veth', 'peer', 'name', f'vb{tag}'),
                    ('link', 'set', f'va{tag}', 'netns', a),
                    ('link', 'set', f'vb{tag}', 'netns', b),
                    ('-n', a, 'addr', 'add', f'{subnet}.1/24', 'dev', f'va{tag}'),
                    ('-n', b, 'addr', 'add', f'{subnet}.2/24', 'dev', f'vb{tag}'),
                    # DDS discovery needs the loopback up as well.
                    ('-n', a, 'link', 'set', 'lo', 'up'), ('-n', b, 'link', 'set', 'lo', 'up'),
                    ('-n', a, 'link', 'set', f'va{tag}', 'up'),
                    ('-n', b, 'link', 'set', f'vb{tag}', 'up')):
            done = _ip(*cmd)
            assert done.returncode == 0, f'ip {" ".join(cmd)}: {done.stderr}'
        yield a, b
    finally:
        _ip('netns', 'del', a)     # takes its veth end, and so the peer, with it
        _ip('netns', 'del', b)
        _ip('link', 'del', f'va{tag}')


def _env(ros_env, side: str, discovery: str = None) -> dict:
    env = dict(os.environ, FASTDDS_BUILTIN_TRANSPORTS='UDPv4',
               ROS_HOME=str(Path(ros_env.home) / side), ROS_LOG_DIR=str(Path(ros_env.home) / side))
    env.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
    env.pop('ROS_STATIC_PEERS', None)
    if discovery:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery
    return env


def _probe(host: str, env: dict, namespace: str, wait_s: float) -> dict:
    done = subprocess.run(['ip', 'netns', 'exec', host, sys.executable, str(PROBE), namespace,
                           str(wait_s), str(WINDOW_S)], env=env, capture_output=True,
                          text=True, timeout=wait_s + WINDOW_S + 60)
    line = next((x for x in done.stdout.splitlines() if x.startswith('RESULT ')), None)
    assert line is not None, done.stdout + done.stderr
    return json.loads(line[len('RESULT '):])


def test_a_second_host_receives_the_telemetry_and_can_call_services(hosts, ros_env, tmp_path):
    rig_host, watcher = hosts
    namespace = ros_env.namespace
    rig = subprocess.Popen(
        ['ip', 'netns', 'exec', rig_host, sys.executable, '-m', 'trms_afc.tools.bringup',
         '--single-process', '--discovery', 'subnet', '--duration', '60', '--no-record',
         '--quiet', '--namespace', namespace.strip('/'), '--out', str(tmp_path / 'rig')],
        env=_env(ros_env, 'rig'), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        blind = _probe(watcher, _env(ros_env, 'blind', 'LOCALHOST'), namespace,
                       NEGATIVE_WAIT_S)
        got = _probe(watcher, _env(ros_env, 'watcher'), namespace, WAIT_S)
    finally:
        rig.send_signal(signal.SIGINT)
        try:
            output, _ = rig.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            rig.kill()
            output, _ = rig.communicate()
    print('remote telemetry:', json.dumps(got))
    assert blind['first_joint_state_s'] is None, 'LOCALHOST discovery must not see the rig'
    assert got['first_joint_state_s'] is not None, output
    rates = got['rates_hz']
    loop_hz = common.find(driver_parameters.DRIVER_PARAMS, 'rate_hz').default
    reference_hz = common.find(reference_parameters.REFERENCE_PARAMS, 'rate_hz').default
    wind_hz = common.find(driver_parameters.DRIVER_PARAMS, 'disturbance_rate_hz').default
    # Rates as sent by a single-process rig on a loaded 2-core machine: most of each.
    assert rates['joint_states'] >= 0.6 * loop_hz, rates
    assert rates['reference'] >= 0.6 * reference_hz, rates
    assert rates['wind_speed'] >= 0.6 * wind_hz, rates
    assert rates['diagnostics'] >= 0.5, rates
    assert got['joint_states_with_effort'] == got['joint_states_counted']
    u_limit = common.find(driver_parameters.DRIVER_PARAMS, 'u_limit').default
    assert 0.0 < got['effort_max_v'] <= u_limit
    assert got['service_available']
    assert [a[0] for a in got['enable_wind']] == [True, True], got['enable_wind']
    assert 'wind off' in got['enable_wind'][0][1] and 'wind on' in got['enable_wind'][1][1]
