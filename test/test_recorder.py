"""
Tests of trms_recorder and the recording layout: bag read back, CSV, Ctrl-C/SIGTERM, series.

The bag is read back through rosbags itself (``Reader`` + the ROS 2 Jazzy typestore), not
through the package's reader, so a broken writer cannot hide behind a matching reader.
"""

import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
import rclpy
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_msgs.msg import Float64
from std_msgs.msg import Float64MultiArray
import yaml

from trms_afc.tools import bringup
from trms_afc.schema import interfaces
from trms_afc.ros import recording
from trms_afc.ros import messages
from trms_afc.nodes.trms_recorder import message_class
from trms_afc.nodes.trms_recorder import TrmsRecorder
from trms_afc.ros.executor import make_executor
from trms_afc.ros.executor import spin

N = 20                 # messages per topic
BAD_COMMAND = [1.0, 2.0, 3.0]
JAZZY = get_typestore(Stores.ROS2_JAZZY)
KNOWN = {'joint_states': 'sensor_msgs/msg/JointState',     # at least these are recorded
         'voltage_command': 'std_msgs/msg/Float64MultiArray',
         'reference': 'sensor_msgs/msg/JointState',
         'afc_controller/state': 'std_msgs/msg/Float64MultiArray',
         'wind_speed': 'std_msgs/msg/Float64',
         'disturbance': 'std_msgs/msg/Float64MultiArray',
         'diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
TYPES = {t.name: t.msg_type for t in recording.TOPICS}


def test_every_trms_topic_is_recorded_once_with_its_publisher_qos():
    assert KNOWN.items() <= TYPES.items()
    assert set(TYPES) == {s.name.replace('~', s.publisher) for s in interfaces.TOPICS}
    assert all(recording.TOPIC_BY_NAME[name].has_csv for name in KNOWN)
    assert recording.TOPIC_BY_NAME['joint_states'].qos == interfaces.STREAM
    assert recording.TOPIC_BY_NAME['diagnostics'].qos == interfaces.RELIABLE
    assert message_class('sensor_msgs/msg/JointState') is JointState
    assert recording.offered_qos(interfaces.STREAM).depth == 1


def _messages(probe, i: int):
    """Return the i-th known message of every topic."""
    stamp = Time(sec=100 + i, nanosec=i)
    return {
        'joint_states': messages.joint_state(stamp, [0.01 * i, -0.02 * i], [0.5, -0.5 * i]),
        'voltage_command': messages.float_array((0.1 * i, -0.1 * i - 1e-9)),
        'reference': messages.joint_state(stamp, [0.2, 0.03 * i], [0.0, 0.1], [0.0, -0.01]),
        'afc_controller/state': messages.float_array(
            [i + k / 7.0 for k in range(12)], interfaces.AFC_STATE_LABELS, rows=2),
        'wind_speed': Float64(data=3.8 + i / 3.0),
        'disturbance': messages.float_array((0.001 * i, -math.pi * i)),
        'diagnostics': messages.diagnostics(probe, 'probe', stamp,
                                            {'ticks': i, 'controller': 'afc'},
                                            level=DiagnosticStatus.WARN),
        'estop': Bool(data=i % 3 == 0),     # a scalar topic: one CSV column, 0 / 1
    }


def _publishers(probe):
    out = {}
    for topic in recording.TOPICS:
        qos = messages.PUBLISHER_QOS[topic.qos]
        out[topic.name] = probe.create_publisher(message_class(topic.msg_type), topic.name, qos)
    return out


def _same_joint_state(read, sent):
    assert list(read.name) == list(sent.name)
    for field in ('position', 'velocity', 'effort'):
        assert list(getattr(read, field)) == list(getattr(sent, field))
    assert (read.header.stamp.sec, read.header.stamp.nanosec) == (
        sent.header.stamp.sec, sent.header.stamp.nanosec)


def _check_equal(name, read, sent):
    if TYPES[name] == 'sensor_msgs/msg/JointState':
        _same_joint_state(read, sent)
    elif name in ('wind_speed', 'estop'):
        assert read.data == sent.data
    elif name == 'diagnostics':
        (r,), (s,) = read.status, sent.status
        assert (r.name, r.hardware_id, r.message, r.level) == (
            s.name, s.hardware_id, s.message, s.level[0])
        pairs = [(kv.key, kv.value) for kv in s.values]
        assert [(kv.key, kv.value) for kv in r.values] == pairs
    else:
        assert list(read.data) == list(sent.data)
        assert [d.label for d in read.layout.dim] == [d.label for d in sent.layout.dim]


def test_recorded_bag_reads_back_with_topics_types_counts_and_values(harness, tmp_path):
    bag, csv_dir = tmp_path / 'bag', tmp_path / 'csv'
    recorder = harness.add(TrmsRecorder(bag=bag, csv_dir=csv_dir, context=harness.context,
                                        namespace=harness.namespace))
    pubs = _publishers(harness.probe)
    assert harness.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()),
                              10.0), 'the recorder did not match every publisher'
    sent = {name: [] for name in pubs}
    for i in range(N):
        for name, msg in _messages(harness.probe, i).items():
            if name in pubs:
                pubs[name].publish(msg)
                sent[name].append(msg)
        harness.spin_until(lambda: False, 0.01)
    bad = Float64MultiArray(data=BAD_COMMAND)
    pubs['voltage_command'].publish(bad)
    sent['voltage_command'].append(bad)
    expected = {name: len(msgs) for name, msgs in sent.items()}
    assert harness.spin_until(lambda: recorder.writer.stats()['received'] == sum(
        expected.values()), 5.0), recorder.writer.stats()
    recorder.mark_start()
    stats = recorder.writer.close()
    assert stats['dropped'] == 0 and not stats['error'], stats

    ns = harness.namespace
    with Reader(bag) as reader:
        topics = reader.topics
        assert {t: (info.msgtype, info.msgcount) for t, info in topics.items()} == {
            f'{ns}/{name}': (TYPES[name], expected[name]) for name in TYPES}
        for conn in reader.connections:
            # The definition Foxglove / PlotJuggler decode with (ros2msg, all dependencies).
            assert conn.msgdef.format == MessageDefinitionFormat.MSG
            assert conn.msgdef.data == JAZZY.generate_msgdef(conn.msgtype, ros_version=2)[0]
            assert conn.digest == JAZZY.hash_rihs01(conn.msgtype)
        read = {name: [] for name in TYPES}
        stamps = []
        for conn, stamp, data in reader.messages():
            read[conn.topic[len(ns) + 1:]].append(JAZZY.deserialize_cdr(data, conn.msgtype))
            stamps.append(stamp)
    assert stamps == sorted(stamps)
    for name, msgs in sent.items():
        for got, want in zip(read[name], msgs):
            _check_equal(name, got, want)

    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert (info['version'], info['storage_identifier']) == (9, 'mcap')
    assert info['relative_file_paths'] == ['bag.mcap'] and info['message_count'] == sum(
        expected.values())
    assert int(info['custom_data'][recording.RUN_START]) > 0

    # The CSV folder: a header row per topic, the same values (a malformed command as NaN).
    header = (csv_dir / 'joint_states.csv').read_text().splitlines()[0]
    assert header == 'time_ns,stamp_ns,pitch.position,pitch.velocity,pitch.effort,' \
                     'yaw.position,yaw.velocity,yaw.effort'
    from_csv, from_bag = recording.load(csv_dir), recording.load(bag)
    assert from_csv.info == from_bag.info
    for name in TYPES:
        assert len(from_bag.tables[name]['time_ns']) == expected[name]
        if not recording.TOPIC_BY_NAME[name].has_csv:
            continue
        assert len(from_csv.tables[name]['time_ns']) == expected[name]
        for column, values in from_bag.tables[name].items():
            got = from_csv.tables[name][column]
            if values.dtype == object:
                assert got.tolist() == values.tolist(), column
            else:
                assert np.array_equal(got, values, equal_nan=True), column
    command = from_csv.tables['voltage_command']
    assert command['u_main'][3] == pytest.approx(0.3) and math.isnan(command['u_main'][-1])
    js = from_csv.tables['joint_states']
    assert list(js['yaw.position']) == [-0.02 * i for i in range(N)]
    assert recording.controller_kind(from_csv) == ''   # the probe is not the controller
    if 'estop' in from_csv.tables:
        assert from_csv.tables['estop']['data'].tolist() == [float(i % 3 == 0) for i in range(N)]


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_recording_cut_short_by_a_signal_still_opens(ros_env, ros_context, tmp_path, sig):
    bag = tmp_path / 'bag'
    cmd = [sys.executable, '-m', 'trms_afc.nodes.trms_recorder', str(bag),
           '--csv', str(tmp_path / 'csv'),
           '--ros-args', '-r', f'__ns:={ros_env.namespace}']
    proc = subprocess.Popen(cmd, env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    node = rclpy.create_node('publisher', context=ros_context, namespace=ros_env.namespace)
    executor = make_executor(ros_context)
    executor.add_node(node)
    pub = node.create_publisher(JointState, 'joint_states', messages.PUBLISHER_QOS['stream'])
    try:
        deadline = time.monotonic() + 20.0
        spin(executor, until=lambda: pub.get_subscription_count() > 0
             or time.monotonic() > deadline or proc.poll() is not None, slice_sec=0.05)
        assert pub.get_subscription_count() > 0, 'the recorder never subscribed'
        sent = 0
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            pub.publish(messages.joint_state(node.get_clock().now().to_msg(), [0.1, 0.2], []))
            sent += 1
            time.sleep(0.01)
        proc.send_signal(sig)       # mid-run: the publisher is still there
        out, _ = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
    assert proc.returncode == 0, out
    assert 'Traceback' not in out, out
    with Reader(bag) as reader:
        counts = {t: info.msgcount for t, info in reader.topics.items()}
        assert 0 < counts[f'{ros_env.namespace}/joint_states'] <= sent, (counts, sent)
        first = next(reader.messages())
    assert JAZZY.deserialize_cdr(first[2], first[0].msgtype).position.tolist() == [0.1, 0.2]
    csv_rows = (tmp_path / 'csv' / 'joint_states.csv').read_text().splitlines()
    assert len(csv_rows) == 1 + counts[f'{ros_env.namespace}/joint_states']


def test_the_recorder_never_overwrites(tmp_path):
    (tmp_path / 'bag').mkdir()
    with pytest.raises(FileExistsError):
        recording.RecordingWriter([('/joint_states', recording.TOPICS[0])], tmp_path / 'bag')
    proc = subprocess.run([sys.executable, '-m', 'trms_afc.nodes.trms_recorder',
                           str(tmp_path / 'bag')],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and 'exists already' in proc.stderr


def test_bringup_replaces_only_a_previous_default_recording(tmp_path):
    args = bringup.parse_args(['--out', str(tmp_path), '--csv'])
    assert bringup.recording_paths(args) == (tmp_path / 'bag', tmp_path / 'csv')
    assert bringup.recording_paths(bringup.parse_args(['--no-record'])) == (None, None)
    previous = tmp_path / 'bag'
    previous.mkdir()
    (previous / 'metadata.yaml').write_text('x')
    (previous / 'bag.mcap').write_text('x')
    assert bringup.make_room(previous, default=False) != ''
    assert bringup.make_room(previous, default=True) == '' and not previous.exists()
    other = tmp_path / 'mine'
    other.mkdir()
    (other / 'notes.txt').write_text('keep me')
    assert 'exists already' in bringup.make_room(other, default=True)
    assert (other / 'notes.txt').is_file()


def _table(topic, rows):
    return recording._table(recording.TOPIC_BY_NAME[topic], rows)


def test_series_holds_the_last_valid_value_at_every_joint_state():
    nan = float('nan')
    js = [(t, 0, 0.1 * k, 0.0, 0.0, -0.1 * k, 0.0, 0.0) for k, t in enumerate((10, 20, 30, 40))]
    js.insert(2, (25, 0, nan, nan, nan, nan, nan, nan))           # a malformed joint state
    tables = {t.name: _table(t.name, []) for t in recording.TOPICS}
    tables.update({
        'joint_states': _table('joint_states', js),
        'reference': _table('reference', [(15, 0, 1.0, 0, 0, 2.0, 0, 0),
                                          (30, 0, 3.0, 0, 0, 4.0, 0, 0)]),
        'voltage_command': _table('voltage_command', [(5, 0.5, -0.5), (21, nan, nan)]),
    })
    rec = recording.Recording(tables, {recording.RUN_START: '20'}, Path('x'))
    s = recording.series(rec)
    assert s['t'].tolist() == pytest.approx([0.0, 1e-8, 2e-8])
    assert s['pitch'].tolist() == pytest.approx([0.1, 0.2, 0.3])
    assert s['ref_pitch'].tolist() == [1.0, 3.0, 3.0]      # the one at 30 counts at 30
    assert s['u_main'].tolist() == [0.5, 0.5, 0.5]         # the NaN command is skipped
    assert np.isnan(s['wind_speed']).all()                 # never received
    whole = recording.series(rec, use_run_start=False)
    assert whole['t'].size == 4 and np.isnan(whole['ref_pitch'][0])


def test_series_carries_the_applied_voltages_and_no_effort_means_unknown():
    types = recording.TYPESTORE.types
    stamp = types['builtin_interfaces/msg/Time'](sec=1, nanosec=0)
    header = types['std_msgs/msg/Header'](stamp=stamp, frame_id='')
    topic = recording.TOPIC_BY_NAME['joint_states']

    def js(effort):
        return types['sensor_msgs/msg/JointState'](
            header=header, name=['pitch', 'yaw'], position=np.array([0.1, 0.2]),
            velocity=np.zeros(2), effort=np.array(effort, dtype=float))
    with_effort = recording.rows(topic, js([2.5, -0.5]))[0]
    without = recording.rows(topic, js([]))[0]
    assert with_effort[1:] == (0.1, 0.0, 2.5, 0.2, 0.0, -0.5)
    assert without[1:3] == (0.1, 0.0) and np.isnan(without[3]) and np.isnan(without[6])
    tables = {t.name: _table(t.name, []) for t in recording.TOPICS}
    tables['joint_states'] = _table('joint_states', [(10,) + with_effort, (20,) + without])
    s = recording.series(recording.Recording(tables, {}, Path('x')))
    assert s['applied_main'][0] == 2.5 and s['applied_tail'][0] == -0.5
    assert np.isnan(s['applied_main'][1])
