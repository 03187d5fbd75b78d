"""Tests of bag_recorder: a subprocess records, is stopped by a signal, the bag is read back."""

from datetime import datetime, timezone
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from coadapt_ros.nodes import conversions as cv
from coadapt_ros.nodes.bag_recorder import BagRecorder, bag_path, rosbags_qos
from coadapt_ros.nodes.bag_recorder import subscription_qos
from coadapt_ros.nodes.qos import JOINT_STATES, LATCHED, STATUS, TOPICS, TRAJECTORY
from coadapt_ros.scene import Obstacle
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from node_fixtures import health_count
from ros_utils import node_process, REPO, ros_fixture, RosHarness  # noqa: F401
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray
import yaml

pytestmark = pytest.mark.ros

NAMES = ['left_s0', 'left_s1', 'left_e0', 'left_e1', 'left_w0', 'left_w1', 'left_w2']
PARAMS_FILE = REPO / 'config' / 'bag_recorder.yaml'
BUILT_IN = ('use_sim_time', 'start_type_description_service')  # declared by every Node


def _recorder(output, **params):
    return node_process('bag_recorder', params_file=PARAMS_FILE,
                        params={'output': str(output), **params})


def _recorded(harness, node, key='messages'):
    """Return a function: the recorder's count ``key`` on /diagnostics (its health)."""
    diagnostics = harness.collect(node, DiagnosticArray, '/diagnostics', STATUS)
    return lambda: health_count(diagnostics, 'bag_recorder', key)


def _publish_session(harness, recorder):
    """Publish a little of everything; return {topic: [messages in order]}."""
    node = harness.node('publisher')
    recorded = _recorded(harness, node)
    obstacles = node.create_publisher(MarkerArray, 'scene/obstacles', LATCHED)
    # Latched before the recorder subscribes: it must still be recorded (transient_local).
    obstacle_msg = cv.obstacle_markers([Obstacle(center=[0.7, 0.3, -0.05], radius=0.1,
                                                 kind='bowl')])
    obstacles.publish(obstacle_msg)
    recorder.start()
    context = node.create_publisher(String, 'task/context', LATCHED)
    feedback = node.create_publisher(JointTrajectory, 'feedback/trajectory', TRAJECTORY)
    states = node.create_publisher(JointState, 'joint_states', JOINT_STATES)
    error = node.create_publisher(Float64, 'learning/error', STATUS)
    extra = node.create_publisher(String, 'extra/chatter', STATUS)  # type found via the graph
    for publisher in (obstacles, context, feedback, states, error, extra):
        assert harness.wait_for_subscribers(publisher, timeout=20.0), recorder.log()
    sent = {'/scene/obstacles': [obstacle_msg]}

    def send(publisher, topic, msg):
        publisher.publish(msg)
        # acknowledged before the next: a shallow writer history never drops one unsent
        harness.wait_delivered(publisher)
        sent.setdefault(topic, []).append(msg)

    send(context, '/task/context', String(data='leaking_bottle'))
    for index in range(5):
        rows = np.linspace(0.0, 0.1 * (index + 1), 20)[:, None] * np.ones((1, 7))
        send(feedback, '/feedback/trajectory', cv.trajectory_msg(rows, NAMES, 4.0))
    for index in range(50):
        send(states, '/joint_states', cv.joint_state_msg(np.full(7, index * 0.01), NAMES))
    send(error, '/learning/error', Float64(data=0.25))
    send(extra, '/extra/chatter', String(data='hello'))
    # the recorder says it has written them all before the stop signal
    total = sum(len(messages) for messages in sent.values())
    assert harness.spin_until(lambda: recorded() >= total, 30.0), recorder.log()
    return sent


def _read_rosbags(path):
    """Return {topic: [raw bytes]} and the connections, read with the rosbags reader."""
    got = {}
    with Reader(path) as reader:
        for connection, _, raw in reader.messages():
            got.setdefault(connection.topic, []).append(bytes(raw))
        connections = {c.topic: c for c in reader.connections}
    return got, connections


def _same(raw_messages, messages):
    """Return whether serialized ``raw_messages`` decode to ``messages``, in order.

    Bytes are not compared (CDR alignment padding is not guaranteed to be zeroed); the
    originals go through serialization too, so float32 fields are rounded alike.
    """
    def wire(msg):
        return deserialize_message(serialize_message(msg), type(msg))
    return len(raw_messages) == len(messages) and all(
        deserialize_message(raw, type(msg)) == wire(msg)
        for raw, msg in zip(raw_messages, messages))


def _check_bag(path, sent):
    assert (path / 'metadata.yaml').is_file()
    got, connections = _read_rosbags(path)
    for topic, messages in sent.items():
        assert _same(got.get(topic, []), messages), f'{topic}: {len(got.get(topic, []))} ' \
            f'recorded, {len(messages)} sent'
    latched = connections['/scene/obstacles'].ext.offered_qos_profiles[0]
    assert latched.durability == QosDurability.TRANSIENT_LOCAL
    assert latched.reliability == QosReliability.RELIABLE
    volatile = connections['/feedback/trajectory'].ext.offered_qos_profiles[0]
    assert volatile.durability == QosDurability.VOLATILE
    typestore = get_typestore(Stores.ROS2_JAZZY)
    trajectory = typestore.deserialize_cdr(got['/feedback/trajectory'][-1],
                                           'trajectory_msgs/msg/JointTrajectory')
    assert list(trajectory.joint_names) == NAMES and len(trajectory.points) == 20
    metadata = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['message_count'] == sum(len(m) for m in sent.values())
    return got


def test_mcap_bag_after_sigterm_is_intact(ros_domain_id, tmp_path):
    output = tmp_path / 'bag'
    with RosHarness() as harness:
        recorder = _recorder(output, topics=[
            'scene/obstacles', 'task/context', 'feedback/trajectory', 'joint_states',
            'learning/error', 'extra/chatter'])
        try:
            sent = _publish_session(harness, recorder)
            assert recorder.stop(signal.SIGTERM, timeout=15.0) == 0, recorder.log()
            assert 'closed' in recorder.log()
        finally:
            recorder.close()
    _check_bag(output, sent)
    (mcap_file,) = output.glob('*.mcap')
    from_mcap = {}
    with open(mcap_file, 'rb') as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
            from_mcap.setdefault(channel.topic, []).append(bytes(message.data))
    for topic, messages in sent.items():
        assert _same(from_mcap[topic], messages), topic


def test_sqlite3_bag_after_sigint(ros_domain_id, tmp_path):
    output = tmp_path / 'bag_db'
    with RosHarness() as harness:
        recorder = _recorder(output, storage='sqlite3')  # default: every contract topic
        try:
            node = harness.node('publisher')
            recorded = _recorded(harness, node)
            context = node.create_publisher(String, 'task/context', LATCHED)
            recorder.start()
            assert harness.wait_for_subscribers(context, timeout=20.0), recorder.log()
            messages = [String(data=f'kind_{i}') for i in range(3)]
            for msg in messages:  # each acknowledged before the next (the writer keeps one)
                context.publish(msg)
                harness.wait_delivered(context)
            assert harness.spin_until(lambda: recorded() >= 3, 30.0), recorder.log()
            assert recorder.stop(signal.SIGINT, timeout=15.0) == 0, recorder.log()
        finally:
            recorder.close()
    assert list(output.glob('*.db3'))
    got, connections = _read_rosbags(output)
    assert _same(got['/task/context'], messages)
    offered = connections['/task/context'].ext.offered_qos_profiles[0]
    assert offered.durability == QosDurability.TRANSIENT_LOCAL


def test_existing_bag_is_not_overwritten(ros_domain_id, tmp_path):
    output = tmp_path / 'taken'
    output.mkdir()
    (output / 'keep.txt').write_text('precious')
    with _recorder(output) as recorder:
        assert recorder.wait(timeout=20.0) == 2
        assert 'exists already' in recorder.log() and 'if_exists:=suffix' in recorder.log()
    assert (output / 'keep.txt').read_text() == 'precious'
    assert list(tmp_path.iterdir()) == [output]


def test_existing_bag_gets_a_suffix_when_asked(ros_domain_id, tmp_path):
    output = tmp_path / 'taken'
    output.mkdir()
    with _recorder(output, if_exists='suffix') as recorder:
        assert recorder.wait_for_log('recording', timeout=20.0), recorder.log()
        assert recorder.stop(signal.SIGTERM) == 0
    (suffixed,) = [p for p in tmp_path.iterdir() if p != output]
    assert suffixed.name.startswith('taken_') and (suffixed / 'metadata.yaml').is_file()


def test_bad_storage_is_refused(ros_domain_id, tmp_path):
    with _recorder(tmp_path / 'x', storage='zip') as recorder:
        assert recorder.wait(timeout=20.0) == 2
        assert 'storage must be one of' in recorder.log()


def test_bag_path_rules(tmp_path):
    now = datetime(2026, 1, 2, 3, 4, 5, tzinfo=timezone.utc)
    assert bag_path(str(tmp_path / 'new')) == tmp_path / 'new'
    assert bag_path('', now=now).name == 'rosbag2_2026_01_02-03_04_05'
    (tmp_path / 'old').mkdir()
    with pytest.raises(FileExistsError, match='never overwritten'):
        bag_path(str(tmp_path / 'old'))
    first = bag_path(str(tmp_path / 'old'), 'suffix', now=now)
    assert first.name == 'old_20260102-030405'
    first.mkdir()
    assert bag_path(str(tmp_path / 'old'), 'suffix', now=now).name == 'old_20260102-030405_1'
    with pytest.raises(ValueError, match='if_exists'):
        bag_path(str(tmp_path / 'x'), 'overwrite')


def test_qos_conversion_and_adaptive_subscription():
    qos = rosbags_qos(LATCHED)
    assert qos.depth == 1 and qos.durability == QosDurability.TRANSIENT_LOCAL
    assert qos.reliability == QosReliability.RELIABLE
    best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
    mixed = subscription_qos([LATCHED, best_effort])
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    assert mixed.durability == DurabilityPolicy.VOLATILE
    latched = subscription_qos([LATCHED])
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert subscription_qos([], TRAJECTORY).reliability == ReliabilityPolicy.RELIABLE


#: Messages of each topic in the 1 kHz flood (one second's worth).
FLOOD_MESSAGES = 1000


def test_best_effort_publisher_and_a_1khz_flood(ros_domain_id, tmp_path):
    """The recorder adapts to a best-effort publisher and keeps up with 1 kHz."""
    output = tmp_path / 'flood'
    with RosHarness() as harness:
        recorder = _recorder(output, topics=['joint_states', 'task/request'])
        try:
            recorder.start()
            node = harness.node('flooder')
            recorded = _recorded(harness, node, '/task/request')
            best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
            states = node.create_publisher(JointState, 'joint_states', best_effort)
            deep = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
            requests = node.create_publisher(JointTrajectory, 'task/request', deep)
            # A reliable reader cannot match a best-effort writer: matching proves adaptation.
            assert harness.wait_for_subscribers(states, timeout=20.0), recorder.log()
            assert harness.wait_for_subscribers(requests, timeout=5.0), recorder.log()
            request = cv.task_request_msg(np.zeros(7), np.full(7, 0.1), NAMES)
            # A fixed count, paced at about 1 kHz: a count that depends on how fast a loaded
            # machine publishes in a fixed time would test the machine, not the recorder.
            sent = FLOOD_MESSAGES
            for index in range(sent):
                requests.publish(request)
                states.publish(cv.joint_state_msg(np.full(7, index * 1e-3), NAMES))
                time.sleep(0.001)
            # the recorder has written (nearly) all of the reliable ones before the stop signal
            assert harness.spin_until(lambda: recorded() >= 0.95 * sent, 30.0), recorder.log()
            assert recorder.alive, recorder.log()
            assert recorder.stop(signal.SIGTERM, timeout=15.0) == 0, recorder.log()
        finally:
            recorder.close()
    got, connections = _read_rosbags(output)
    assert len(got['/task/request']) >= 0.95 * sent  # reliable; the reader queue holds 100
    assert len(got['/joint_states']) > 0
    offered = connections['/joint_states'].ext.offered_qos_profiles[0]
    assert offered.reliability == QosReliability.BEST_EFFORT


def test_config_file_lists_every_parameter_with_its_default(ros, tmp_path):
    values = yaml.safe_load(PARAMS_FILE.read_text())['/**']['ros__parameters']
    node = ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag'))]))
    declared = {n: node.get_parameter(n).value for n in node.list_parameters([], 0).names
                if n not in BUILT_IN}
    assert set(values) == set(declared)
    for name, value in values.items():
        got = declared[name]
        expected = str(tmp_path / 'bag') if name == 'output' else value
        assert (list(got) if isinstance(got, (list, tuple)) else got) == expected, name
        assert node.describe_parameter(name).description, name
    assert values['topics'] == sorted(TOPICS)


def test_recorded_sim_run_loads_as_a_demonstration(ros_domain_id, tmp_path):
    """A bag of sim_node's joint_states is a demonstration the imitation node can learn from."""
    from coadapt_ros.demonstrations import load_joint_state_bag
    output = tmp_path / 'demo_bag'
    goal = np.array([0.4, -0.35, 0.1, 1.0, 0.2, 1.0, 0.3])
    with RosHarness() as harness, node_process('sim_node', params={
            'real_time_factor': 2.0}) as sim, _recorder(output, topics=['joint_states']) as rec:
        probe = harness.node('user')
        recorded = _recorded(harness, probe, '/joint_states')
        reports = harness.collect(probe, String, 'sim/execution', STATUS)
        trajectories = probe.create_publisher(JointTrajectory, 'arm/joint_trajectory',
                                              TRAJECTORY)
        assert harness.wait_for_subscribers(trajectories, timeout=20.0), sim.log()
        assert rec.wait_for_log('recording', timeout=20.0), rec.log()
        # rest at the start, as a kinesthetic recording has: a second of it recorded (100 Hz)
        assert harness.spin_until(lambda: recorded() >= 100, 30.0), rec.log()
        trajectories.publish(cv.trajectory_msg(goal[None], NAMES, times=[2.0]))
        assert harness.spin_until(lambda: len(reports) > 0, 20.0), sim.log()
        at_goal = recorded()
        # and half a second of rest at the goal
        assert harness.spin_until(lambda: recorded() >= at_goal + 50, 30.0), rec.log()
        assert rec.stop(signal.SIGTERM, timeout=15.0) == 0, rec.log()
    times, positions = load_joint_state_bag(output)
    assert times[-1] > 1.0
    np.testing.assert_allclose(positions[-1], goal, atol=0.02)
    assert np.ptp(positions[:, 0]) > 0.3  # the movement itself was recorded


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_sigkilled_recorder_leaves_a_bag_the_reindex_command_recovers(ros, tmp_path, storage):
    """SIGKILL: no metadata.yaml; coadapt-bag-reindex makes every flushed message readable."""
    output = tmp_path / 'killed'
    recorder = _recorder(output, storage=storage, flush_interval=0.2,
                         topics=['feedback/trajectory', 'scene/obstacles'])
    node = ros.node('publisher')
    durable = _recorded(ros, node, 'durable')
    deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)  # none dropped by the writer
    feedback = node.create_publisher(JointTrajectory, 'feedback/trajectory', deep)
    with recorder:
        assert ros.wait_for_subscribers(feedback, timeout=20.0), recorder.log()
        sent = []
        for index in range(20):
            rows = np.linspace(0.0, 0.01 * (index + 1), 50)[:, None] * np.ones((1, 7))
            sent.append(cv.trajectory_msg(rows, NAMES, 4.0))
            feedback.publish(sent[-1])
        files = list(output.glob('*.mcap')) + list(output.glob('*.db3'))
        assert files
        storage_file = files[0]

        def in_the_file():  # flushed: the file holds them (sqlite3: committed rows)
            if storage == 'mcap':
                return storage_file.stat().st_size > 20 * 50 * 7 * 8
            import sqlite3
            with sqlite3.connect(f'file:{storage_file}?mode=ro', uri=True) as db:
                return db.execute('SELECT count(*) FROM messages').fetchone()[0] >= 20
        # the recorder says a flush made all 20 durable, and the file holds them
        assert ros.spin_until(lambda: durable() >= 20, 30.0), recorder.log()
        assert ros.spin_until(in_the_file, 20.0), recorder.log()
        recorder.stop(sig=signal.SIGKILL)
    assert not (output / 'metadata.yaml').exists()
    with pytest.raises(Exception):
        Reader(output).open()  # unreadable as it is
    done = subprocess.run([str(Path(sys.executable).parent / 'coadapt-bag-reindex'),
                           str(output)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert '20 message(s)' in done.stdout, done.stdout
    got, connections = _read_rosbags(output)
    assert _same(got['/feedback/trajectory'], sent)
    assert '/feedback/trajectory' in connections
    if storage == 'mcap':  # the mcap library reads the repaired file too
        with open(storage_file, 'rb') as stream:
            raw = [bytes(m.data) for _, _, m in make_reader(stream).iter_messages()]
        assert _same(raw, sent)
    again = subprocess.run([str(Path(sys.executable).parent / 'coadapt-bag-reindex'),
                            str(output)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 1 and 'exists' in again.stderr  # never silently overwritten


def test_reindex_refuses_what_is_not_a_bag(tmp_path):
    from coadapt_ros.apps.bag_reindex import main
    assert main([str(tmp_path / 'nothing')]) == 1
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'bag.mcap').write_bytes(b'not mcap at all')
    assert main([str(tmp_path / 'bag')]) == 1


def test_reindex_says_why_a_bag_killed_before_its_first_flush_is_empty(tmp_path, capsys):
    from coadapt_ros.apps.bag_reindex import main
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'bag.mcap').write_bytes(b'')   # what such a bag holds
    assert main([str(tmp_path / 'bag')]) == 1
    assert 'died before it flushed anything' in capsys.readouterr().err


def _limited_recorder(tmp_path, output, file_size, **params):
    """Return a bag_recorder whose files may not grow past ``file_size`` bytes (a full disk).

    Writes past it fail with EFBIG ("File too large"), as they would with ENOSPC on a full
    disk (Python ignores SIGXFSZ).
    """
    from coadapt_ros.clients.launch import executable
    wrapper = tmp_path / 'bag_recorder_limited'
    wrapper.write_text(
        f'#!{sys.executable}\nimport os, resource, sys\n'
        f'resource.setrlimit(resource.RLIMIT_FSIZE, ({file_size}, {file_size}))\n'
        f'os.execv({executable("bag_recorder")!r}, '
        f'[{executable("bag_recorder")!r}] + sys.argv[1:])\n')
    wrapper.chmod(0o755)
    return node_process(str(wrapper), params_file=PARAMS_FILE,
                        params={'output': str(output), **params})


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_disk_error_stops_the_recording_not_the_node_and_keeps_what_was_written(
        ros, tmp_path, storage):
    """Writes that fail (the disk full): one clear error, the node runs on, the bag is kept."""
    output = tmp_path / 'full'
    recorder = _limited_recorder(tmp_path, output, 200_000, storage=storage,
                                 flush_interval=0.1, topics=['feedback/trajectory'])
    node = ros.node('publisher')
    durable = _recorded(ros, node, 'durable')
    deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    feedback = node.create_publisher(JointTrajectory, 'feedback/trajectory', deep)
    sent = []
    with recorder:
        assert ros.wait_for_subscribers(feedback, timeout=20.0), recorder.log()
        for index in range(5):  # about 15 kB: durable before the disk fills
            rows = np.linspace(0.0, 0.01 * (index + 1), 50)[:, None] * np.ones((1, 7))
            sent.append(cv.trajectory_msg(rows, NAMES, 4.0))
            feedback.publish(sent[-1])
            ros.wait_delivered(feedback)
        assert ros.spin_until(lambda: durable() >= 5, 30.0), recorder.log()
        for index in range(200):  # about 600 kB: far past the limit
            rows = np.linspace(0.0, 0.02 * (index + 1), 50)[:, None] * np.ones((1, 7))
            feedback.publish(cv.trajectory_msg(rows, NAMES, 4.0))
            ros.wait_delivered(feedback)
        assert recorder.wait_for_log('recording stopped', timeout=30.0), recorder.log()
        assert recorder.alive, recorder.log()
        log = recorder.log()
        assert str(output) in log and 'Traceback' not in log, log
        assert recorder.stop(signal.SIGTERM, timeout=15.0) == 0, recorder.log()
        log = recorder.log()
    assert 'Traceback' not in log and 'repaired' in log, log
    got, _ = _read_rosbags(output)   # readable as it is: metadata.yaml written
    recorded = got['/feedback/trajectory']
    assert len(recorded) >= 5
    assert _same(recorded[:5], sent)


def test_reindex_refuses_a_bag_being_recorded(ros, tmp_path, capsys):
    """A live recording is never cut or given a metadata.yaml; once stopped, it is whole."""
    from coadapt_ros.apps.bag_reindex import main
    output = tmp_path / 'live'
    node = ros.node('publisher')
    durable = _recorded(ros, node, 'durable')
    deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    feedback = node.create_publisher(JointTrajectory, 'feedback/trajectory', deep)
    sent = [cv.trajectory_msg(np.full((20, 7), 0.01 * i), NAMES, 4.0) for i in range(10)]
    with _recorder(output, flush_interval=0.1, topics=['feedback/trajectory']) as recorder:
        assert ros.wait_for_subscribers(feedback, timeout=20.0), recorder.log()
        for msg in sent[:5]:
            feedback.publish(msg)
            ros.wait_delivered(feedback)
        assert ros.spin_until(lambda: durable() >= 5, 30.0), recorder.log()
        (storage_file,) = output.glob('*.mcap')
        before = storage_file.read_bytes()
        assert main([str(output)]) == 1
        assert 'being recorded' in capsys.readouterr().err
        assert not (output / 'metadata.yaml').exists()
        assert storage_file.read_bytes()[:len(before)] == before   # nothing cut
        for msg in sent[5:]:
            feedback.publish(msg)
            ros.wait_delivered(feedback)
        assert ros.spin_until(lambda: durable() >= 10, 30.0), recorder.log()
        assert recorder.stop(signal.SIGTERM, timeout=15.0) == 0, recorder.log()
    got, _ = _read_rosbags(output)
    assert _same(got['/feedback/trajectory'], sent)


def _health(node, key):
    """Return the value ``key`` of ``node``'s health, None if it has none."""
    values = {v.key: v.value for v in node.health.status().values}
    return values.get(key)


def test_durable_is_said_only_once_the_fsync_is_done(ros, tmp_path, monkeypatch):
    """The durable count announces data on disk: after the fsync, not when it is asked for."""
    import threading
    from coadapt_ros.nodes import bag_recorder
    release, syncing = threading.Event(), threading.Event()
    real_fsync = os.fsync

    def slow_fsync(fd):
        syncing.set()
        assert release.wait(30.0)
        real_fsync(fd)
    monkeypatch.setattr(bag_recorder.os, 'fsync', slow_fsync)
    node = ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag')), Parameter('flush_interval', value=60.0),
        Parameter('topics', value=['task/context'])]))
    publisher = ros.node('publisher').create_publisher(String, 'task/context', LATCHED)
    try:
        assert ros.wait_for_subscribers(publisher, timeout=20.0)
        publisher.publish(String(data='leaking_bottle'))
        assert ros.spin_until(lambda: node.counts.get('/task/context') == 1, 10.0)
        assert node.flush()
        assert syncing.wait(10.0)
        assert _health(node, 'durable') is None   # asked for, not done: not said
    finally:
        release.set()
    assert ros.spin_until(lambda: _health(node, 'durable') == '1', 10.0)


def test_a_failed_fsync_stops_the_recording(ros, tmp_path, monkeypatch):
    """An fsync that fails (EIO: the data may be lost) is a failed write, not swallowed."""
    import errno
    from coadapt_ros.nodes import bag_recorder

    def failing_fsync(fd):
        raise OSError(errno.EIO, 'Input/output error')
    monkeypatch.setattr(bag_recorder.os, 'fsync', failing_fsync)
    output = tmp_path / 'bag'
    node = ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(output)), Parameter('flush_interval', value=60.0),
        Parameter('topics', value=['task/context'])]))
    publisher = ros.node('publisher').create_publisher(String, 'task/context', LATCHED)
    assert ros.wait_for_subscribers(publisher, timeout=20.0)
    publisher.publish(String(data='leaking_bottle'))
    assert ros.spin_until(lambda: node.counts.get('/task/context') == 1, 10.0)
    assert node.flush()
    assert ros.spin_until(lambda: node.failure is not None, 10.0)
    assert 'Input/output error' in node.failure and str(output) in node.failure
    assert node.health.status().level == DiagnosticStatus.ERROR
    assert _health(node, 'durable') is None


def test_a_bad_topic_name_is_one_line_and_leaves_no_bag(ros_domain_id, tmp_path):
    output = tmp_path / 'never'
    with _recorder(output, topics=['joint_states', 'bad topic!']) as recorder:
        assert recorder.wait(timeout=20.0) == 2, recorder.log()
        log = recorder.log()
    assert "'bad topic!' is not a valid topic name" in log and 'Traceback' not in log, log
    assert not output.exists()   # a later run with the same output is not refused


def test_a_bag_folder_made_meanwhile_is_one_line(ros_domain_id, tmp_path, monkeypatch, capsys):
    """Two recorders racing for one folder: the loser says so in one line (exit 2)."""
    from coadapt_ros.nodes import bag_recorder
    from coadapt_ros.nodes.runtime import run_node
    taken = tmp_path / 'taken'
    taken.mkdir()
    monkeypatch.setattr(bag_recorder, 'bag_path', lambda output, if_exists: taken)
    assert run_node(BagRecorder, ['--ros-args', '-p', f'output:={taken}']) == 2
    err = capsys.readouterr().err
    assert 'cannot create the bag' in err and str(taken) in err, err
    assert list(taken.iterdir()) == []


def test_a_topic_that_changes_type_is_reported(ros, tmp_path):
    """A publisher of another type on a recorded topic is not recorded: said, not silent."""
    node = ros.add(BagRecorder(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag')),
        Parameter('discovery_period', value=0.05), Parameter('topics', value=['extra/chatter'])]))
    publisher = ros.node('publisher')
    chatter = publisher.create_publisher(String, 'extra/chatter', STATUS)
    assert ros.wait_for_subscribers(chatter, timeout=20.0)
    publisher.destroy_publisher(chatter)

    def reported():
        return 'std_msgs/msg/Float64' in (_health(node, 'last_error') or '')
    with RosHarness() as other:   # a participant of its own: one type per topic in each
        numbers = other.node('numbers').create_publisher(Float64, 'extra/chatter', STATUS)
        numbers.publish(Float64(data=1.0))
        assert ros.spin_until(reported, 10.0), node.health.status()
    error = _health(node, 'last_error')
    assert '/extra/chatter' in error and 'std_msgs/msg/String' in error, error
    # the String messages that are recorded keep the warning up, not back to OK
    chatter = publisher.create_publisher(String, 'extra/chatter', STATUS)
    assert ros.wait_for_subscribers(chatter, timeout=20.0)
    chatter.publish(String(data='recorded'))
    assert ros.spin_until(lambda: node.counts.get('/extra/chatter', 0) >= 1, 10.0)
    status = node.health.status()
    assert status.level == DiagnosticStatus.WARN and 'Float64' in status.message, status
