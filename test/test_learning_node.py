"""learning_node: pairing feedback with what it corrects, persistence, reset, crash recovery."""

import json
import signal
import threading
import time

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray
import yaml

from coadapt_ros.learning import CoactiveLearner, learning_error, WeightStore
from coadapt_ros.nodes import conversions, learning_node, qos
from coadapt_ros.nodes.learning_node import default_weights_file, LearningNode
from coadapt_ros.util.resources import share_path
from node_fixtures import (BackgroundSpin, config_parameters, declared_parameters, JOINTS,
                           obstacles_msg, publish_at_rate, scenario, statuses)
from ros_utils import node_process

pytestmark = pytest.mark.ros

STAMP = Time(sec=1234, nanosec=5678)


def trajectories():
    """Return y_D, std, adapted and feedback (200, 7): same start and goal, different bumps."""
    _, start, goal = scenario()
    s = np.linspace(0.0, 1.0, 200)[:, None]
    bump = np.sin(np.pi * s)
    y_d = start + (goal - start) * s
    std = np.full_like(y_d, 0.02)
    adapted = y_d + bump * np.array([0.0, -0.2, 0.0, 0.3, 0.0, 0.0, 0.0])
    feedback = y_d + bump * np.array([0.15, -0.1, 0.0, 0.2, 0.0, 0.0, 0.0])
    return y_d, std, adapted, feedback


class Client:
    """Stands in for the other nodes: publishes their outputs, collects the learner's.

    ``target`` is the learning_node when it runs in-process: inputs are then handed on once
    it has taken them; for a subprocess (None), once its readers acknowledged them.
    """

    def __init__(self, ros, target=None):
        self.ros = ros
        self.target = target
        node = self.node = ros.node('others')
        self.weights = ros.collect(node, String, 'reward/weights', qos.LATCHED)
        self.error = ros.collect(node, Float64, 'learning/error', qos.STATUS)
        self.status = ros.collect(node, String, 'learning/status', qos.STATUS)
        self.pubs = {topic: node.create_publisher(kind, topic, qos.topic_qos(topic))
                     for topic, kind in (('imitation/trajectory', JointTrajectory),
                                         ('imitation/std', JointTrajectory),
                                         ('adaptation/trajectory', JointTrajectory),
                                         ('feedback/accepted', JointTrajectory),
                                         ('scene/obstacles', MarkerArray),
                                         ('task/context', String))}
        self.reset = node.create_client(Trigger, 'learning/reset')

    def deliver(self, topic, msg):
        """Publish ``msg`` on ``topic``; return once the learner has it (see ros.deliver)."""
        self.ros.deliver(self.pubs[topic], msg, self.target, timeout=30.0)

    def publish_situation(self, stamp=STAMP, adapted=True):
        """Publish context, scene, imitation and (optionally) the adapted trajectory.

        Each is delivered before the next is published: the adapted trajectory comes after
        its scene, and everything before the feedback that follows.
        """
        y_d, std, y, _ = trajectories()
        scene, _, _ = scenario()
        self.deliver('task/context', String(data='leaking_bottle'))
        self.deliver('scene/obstacles', obstacles_msg(scene.obstacles))
        times = np.linspace(0.0, 10.0, 200)
        self.deliver('imitation/trajectory',
                     conversions.trajectory_msg(y_d, JOINTS, times=times, stamp=stamp))
        self.deliver('imitation/std', conversions.std_msg(std, JOINTS, times=times, stamp=stamp))
        if adapted:
            self.deliver('adaptation/trajectory',
                         conversions.trajectory_msg(y, JOINTS, times=times, stamp=stamp))

    def send_feedback(self, positions, timeout=5.0):
        """Publish a feedback/accepted trajectory; return the next learning/status (dict)."""
        pub = self.pubs['feedback/accepted']
        assert self.ros.wait_for_subscribers(pub, timeout=timeout)
        count = len(self.status)
        pub.publish(conversions.trajectory_msg(positions, JOINTS, duration=10.0))
        assert self.ros.spin_until(lambda: self.answers(count), timeout)
        return self.answers(count)[0]

    def answers(self, count):
        """Return the statuses after the first ``count`` that answer a feedback.

        (Not 'ready', nor the 'learning' / 'queued' that say an update was taken.)
        """
        return [s for s in statuses(self.status)[count:] if s['status'] not in PROGRESS]

    def latest_weights(self):
        """Return the latest reward/weights table."""
        return json.loads(self.weights.last.data)


#: learning/status reports that answer no feedback: start-up, and "taken, being learned".
PROGRESS = ('ready', 'learning', 'queued')


def make_node(ros, path, **params):
    # the plumbing tests use the paper's rule (no re-adaptation): quick, whatever the load
    params.setdefault('rule', 'paper')
    overrides = [Parameter('weights_file', value=str(path))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(LearningNode(context=ros.context, parameter_overrides=overrides))


def test_feedback_updates_persists_and_publishes_the_weights(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    client.target = make_node(ros, path)
    assert ros.spin_until(lambda: len(client.weights))
    assert client.latest_weights()['objects'] == {}  # nothing learned yet
    client.publish_situation()
    _, _, adapted, feedback = trajectories()
    reply = client.send_feedback(feedback)
    assert reply['status'] == 'updated', reply
    assert ros.spin_until(lambda: len(client.error) and len(client.weights) >= 2)
    assert client.error.last.data == pytest.approx(learning_error(feedback, adapted))
    table = client.latest_weights()
    entry = table['objects']['leaking_bottle']
    assert entry['iterations'] == 1 and entry['obstacles']['bowl']['iterations'] == 1
    assert table == WeightStore(path).table()  # what is published is what is on disk


def test_the_checked_rule_re_adapts_with_the_adaptation_parameters(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    node = client.target = make_node(ros, path, rule='checked', horizon=7, time_limit=20.0)
    assert node.get_parameter('mode').value == 'mpc'
    configs = []
    real = node._adapt_config
    node._adapt_config = lambda times: configs.append(real(times)) or configs[-1]
    client.publish_situation()
    _, _, adapted, feedback = trajectories()
    reply = client.send_feedback(feedback, timeout=120.0)
    assert reply['status'] == 'updated' and reply['rule'] == 'checked', reply
    assert 1 <= reply['adaptations'] <= CoactiveLearner(None).budget
    assert reply['error'] == pytest.approx(learning_error(feedback, adapted))
    assert reply['error_after'] <= reply['error']  # never further from the correction
    assert set(reply['step']) == {'length'} and isinstance(reply['accepted'], bool)
    config = configs[-1]
    assert config.horizon == 7 and config.time_limit == 20.0 and config.mode == 'mpc'
    assert config.duration == pytest.approx(10.0) and config.velocity_limits
    entry = WeightStore(path).history()[-1]['report']
    assert entry['adaptations'] == reply['adaptations']


def test_feedback_with_nothing_to_correct_is_rejected_and_changes_nothing(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    client.target = make_node(ros, path)
    _, _, _, feedback = trajectories()
    reply = client.send_feedback(feedback)
    assert reply['status'] == 'rejected' and 'nothing to correct' in reply['reason']
    # an adapted trajectory whose imitation was never seen cannot be learned from either
    client.publish_situation()
    other = Time(sec=99)
    y_d, _, y, _ = trajectories()
    client.deliver('adaptation/trajectory',
                   conversions.trajectory_msg(y, JOINTS, duration=10.0, stamp=other))
    reply = client.send_feedback(feedback)
    assert reply['status'] == 'rejected' and 'imitation' in reply['reason']
    assert not path.exists()


def test_mismatched_and_malformed_feedback_is_rejected(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    client.target = make_node(ros, path)
    client.publish_situation()
    _, _, _, feedback = trajectories()
    shifted = feedback.copy()
    shifted[0] += 0.3
    reply = client.send_feedback(shifted)
    assert reply['status'] == 'rejected' and 'does not start at' in reply['reason']
    wrong_goal = feedback.copy()
    wrong_goal[-1, 2] += 0.3
    reply = client.send_feedback(wrong_goal)
    assert reply['status'] == 'rejected' and 'does not end at' in reply['reason']
    msg = conversions.trajectory_msg(feedback, JOINTS, duration=10.0)
    msg.points[10].positions[1] = float('nan')
    count = len(client.status)
    client.pubs['feedback/accepted'].publish(msg)
    assert ros.spin_until(lambda: client.answers(count))
    assert client.answers(count)[0]['status'] == 'rejected'
    _, _, adapted, _ = trajectories()
    reply = client.send_feedback(adapted)   # the robot's own trajectory sent back
    assert reply['status'] == 'rejected' and 'adapted trajectory itself' in reply['reason']
    assert not path.exists()
    assert client.send_feedback(feedback)['status'] == 'updated'  # still working


def test_a_long_update_runs_aside_the_node_answers_and_queued_feedback_is_learned_in_order(
        ros, tmp_path, monkeypatch):
    """A checked update of a person's correction takes up to a minute: the node stays live."""
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    monkeypatch.setattr(learning_node, 'QUEUE_LIMIT', 1)   # one may wait; a second is refused
    node = client.target = make_node(ros, path)
    client.publish_situation()
    release, real = threading.Event(), node._learner.update

    def slow_update(*args, **kwargs):
        assert release.wait(30.0)
        return real(*args, **kwargs)
    node._learner.update = slow_update
    _, _, _, feedback = trajectories()
    count = len(client.status)
    pub = client.pubs['feedback/accepted']
    for _ in range(2):
        pub.publish(conversions.trajectory_msg(feedback, JOINTS, duration=10.0))
    assert ros.spin_until(lambda: len(statuses(client.status)[count:]) >= 2)
    taken = statuses(client.status)[count:count + 2]
    assert [t['status'] for t in taken] == ['learning', 'queued'] and taken[1]['ahead'] == 1
    # the node is not stuck in the update: it answers the reset (refused: the queued feedback
    # corrects trajectories of these weights) and takes other inputs
    reply = ros.call(client.reset, Trigger.Request())
    assert not reply.success and '2 update(s) running or waiting' in reply.message
    client.deliver('task/context', String(data='knife'))
    assert node._task_context == 'knife'
    # one waits already: the next is refused, not silently dropped
    pub.publish(conversions.trajectory_msg(feedback, JOINTS, duration=10.0))
    assert ros.spin_until(lambda: any(s['status'] == 'rejected'
                                      for s in statuses(client.status)[count:]))
    assert not path.exists()   # nothing learned yet
    release.set()
    assert ros.spin_until(lambda: len([s for s in statuses(client.status)[count:]
                                       if s['status'] == 'updated']) == 2, timeout=20.0)
    updated = [s for s in statuses(client.status)[count:] if s['status'] == 'updated']
    assert [u['iteration']['base'] for u in updated] == [1, 2]   # in order, both learned
    assert [u['waiting'] for u in updated] == [1, 0]
    assert WeightStore(path).iterations('leaking_bottle') == 2
    assert ros.call(client.reset, Trigger.Request()).success   # idle again


def test_shutdown_abandons_a_running_update_before_its_next_adaptation(
        ros, tmp_path, monkeypatch):
    """Stopping must not wait out (or leave computing) a checked update: it is dropped whole."""
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    node = client.target = make_node(ros, path, rule='checked')
    client.publish_situation()
    entered, release, calls = threading.Event(), threading.Event(), []
    real = learning_node.adaptation.adapt

    def held_adapt(*args, **kwargs):
        calls.append(1)
        entered.set()
        assert release.wait(30.0)
        return real(*args, **kwargs)
    monkeypatch.setattr(learning_node.adaptation, 'adapt', held_adapt)
    _, _, _, feedback = trajectories()
    client.pubs['feedback/accepted'].publish(
        conversions.trajectory_msg(feedback, JOINTS, duration=10.0))
    assert ros.spin_until(entered.is_set, timeout=30.0)
    stopped = []
    stopper = threading.Thread(target=lambda: stopped.append(node._updates.stop(timeout=30.0)))
    stopper.start()
    deadline = time.monotonic() + 10.0
    while not node._updates.stopping and time.monotonic() < deadline:
        time.sleep(0.01)
    assert node._updates.stopping   # stop asked while the adaptation runs
    release.set()
    stopper.join(40.0)
    assert stopped == [True]
    assert len(calls) == 1   # the checked rule re-adapts dozens of times; it stopped at one
    assert not path.exists()   # nothing of the abandoned update was kept
    ros.settle(node, client.node)   # every status it published is here
    assert not any(s['status'] in ('updated', 'error') for s in statuses(client.status))


def test_reset_returns_to_the_initial_weights(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    client.target = make_node(ros, path)
    client.publish_situation()
    assert client.send_feedback(trajectories()[3])['status'] == 'updated'
    assert ros.call(client.reset, Trigger.Request()).success
    assert ros.spin_until(lambda: client.latest_weights()['objects'] == {})
    assert WeightStore(path).table()['objects'] == {}


def test_reset_is_accepted_as_soon_as_learning_status_says_updated(ros, tmp_path):
    """'updated' must mean idle: a slow announcement may not leave the update counted."""
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    node = client.target = make_node(ros, path)
    client.publish_situation()
    real = node._announce

    def slow_announce(*args):
        real(*args)         # publishes 'updated' ...
        time.sleep(0.5)     # ... and the reset below comes in before the thread moves on
    node._announce = slow_announce
    assert client.send_feedback(trajectories()[3])['status'] == 'updated'
    reply = ros.call(client.reset, Trigger.Request())
    assert reply.success, reply.message


def test_restart_reloads_and_republishes_the_weights(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    first = client.target = make_node(ros, path)
    client.publish_situation()
    assert client.send_feedback(trajectories()[3])['status'] == 'updated'
    learned = WeightStore(path).table()
    ros.executor.remove_node(first)
    first.destroy_node()
    late = Client(ros)  # a subscriber that joins after the restart still gets them
    make_node(ros, path)
    assert ros.spin_until(lambda: len(late.weights))
    assert late.latest_weights() == learned


def test_a_broken_weights_file_is_reported_and_never_overwritten(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    path.write_text('format: coadapt_ros/reward_weights\nversion: 1\nobjects: {oops\n')
    original = path.read_bytes()
    client = Client(ros)
    client.target = make_node(ros, path)
    client.publish_situation()
    reply = client.send_feedback(trajectories()[3])
    assert reply['status'] == 'rejected' and str(path) in reply['reason']
    assert 'learning/reset' in reply['reason']
    assert len(client.weights) == 0  # no weights claimed from a file that cannot be read
    assert path.read_bytes() == original
    # an explicit reset keeps the broken file aside and starts afresh
    assert ros.call(client.reset, Trigger.Request()).success
    assert (tmp_path / 'w.yaml.broken-1').read_bytes() == original
    assert ros.spin_until(lambda: len(client.weights))
    assert client.send_feedback(trajectories()[3])['status'] == 'updated'


def test_a_1khz_flood_of_feedback_is_survived(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    client.target = make_node(ros, path)
    client.publish_situation()
    feedback = trajectories()[3]
    good = conversions.trajectory_msg(feedback, JOINTS, duration=10.0)
    bad = conversions.trajectory_msg(feedback, JOINTS, duration=10.0)
    bad.points[3].positions[0] = float('inf')
    flood = [good if i % 100 == 0 else bad for i in range(1000)]
    pub = client.pubs['feedback/accepted']
    assert ros.wait_for_subscribers(pub)
    with BackgroundSpin(ros):
        publish_at_rate(pub, flood, rate=1000.0)
    ros.settle(client.node, client.target)  # the learner has taken what it kept of the flood
    assert ros.spin_until(lambda: client.target._updates.pending() == 0, timeout=30.0)
    ros.settle(client.target, client.node)  # and the weights it published last are here
    assert WeightStore(path).table() == client.latest_weights()
    assert client.send_feedback(feedback)['status'] == 'updated'


def test_default_weights_file_is_under_ros_home(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    assert default_weights_file() == tmp_path / 'coadapt_ros' / 'weights.yaml'
    monkeypatch.delenv('ROS_HOME')
    assert str(default_weights_file()).endswith('.ros/coadapt_ros/weights.yaml')


def test_config_file_holds_every_parameter_with_its_default(ros, tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    node = ros.add(LearningNode(context=ros.context))
    assert config_parameters('learning_node.yaml') == declared_parameters(node)


def _first_update(proc, pub, msg, timeout=30.0):
    """Publish ``msg`` (after the situation was delivered); return whether the node updated."""
    pub.publish(msg)
    return proc.wait_for_log('updated', timeout)


def test_a_bad_rule_stops_the_entry_point_with_a_clear_error(ros_domain_id, tmp_path):
    with node_process('learning_node', params={'weights_file': str(tmp_path / 'w.yaml'),
                                               'rule': 'bogus'}) as proc:
        assert proc.wait(timeout=30.0) == 2
        assert 'cannot start' in proc.log() and 'bogus' in proc.log()


def test_a_weights_file_that_is_a_folder_stops_the_entry_point(ros_domain_id, tmp_path):
    folder = tmp_path / 'weights.yaml'
    folder.mkdir()
    with node_process('learning_node', params={'weights_file': str(folder)}) as proc:
        assert proc.wait(timeout=30.0) == 2
        assert 'cannot start' in proc.log() and 'is a directory' in proc.log()
    assert folder.is_dir()  # never moved aside or replaced


def test_kill_9_while_writing_then_restart_reloads_the_last_complete_weights(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    config = share_path('config', 'learning_node.yaml')
    client = Client(ros)
    _, _, _, feedback = trajectories()
    good = conversions.trajectory_msg(feedback, JOINTS, duration=10.0)
    for _ in range(2):
        with node_process('learning_node', params_file=config,
                          params={'weights_file': str(path), 'rule': 'paper'}) as proc:
            assert proc.wait_for_log('ready', timeout=30.0), proc.log()
            pub = client.pubs['feedback/accepted']
            assert ros.wait_for_subscribers(pub, timeout=30.0), proc.log()
            client.publish_situation()
            assert _first_update(proc, pub, good), proc.log()
            with BackgroundSpin(ros):  # keep it busy writing, then kill it mid-stream
                publish_at_rate(pub, [good] * 150, rate=300.0)
                proc.process.send_signal(signal.SIGKILL)
                proc.process.wait(timeout=5.0)
    late = Client(ros)   # a reader of its own: none of the killed runs' samples wait in it
    with node_process('learning_node', params_file=config,
                      params={'weights_file': str(path)}) as proc:
        assert ros.spin_until(lambda: len(late.weights) > 0, 30.0), proc.log()
        table = late.latest_weights()
        assert table == WeightStore(path).table()  # the file loads: it is complete
        assert table['objects']['leaking_bottle']['iterations'] >= 2
        assert proc.stop() == 0


def test_ctrl_c_during_a_checked_update_exits_cleanly_and_leaves_a_loadable_store(
        ros, tmp_path):
    """The update runs on its own thread: Ctrl-C must neither hang nor tear the store."""
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    _, _, _, feedback = trajectories()
    with node_process('learning_node', params_file=share_path('config', 'learning_node.yaml'),
                      params={'weights_file': str(path)}) as proc:   # the checked rule
        assert proc.wait_for_log('ready', timeout=30.0), proc.log()
        pub = client.pubs['feedback/accepted']
        assert ros.wait_for_subscribers(pub, timeout=30.0), proc.log()
        client.publish_situation()
        pub.publish(conversions.trajectory_msg(feedback, JOINTS, duration=10.0))
        assert proc.wait_for_log('learning {', timeout=30.0), proc.log()
        assert proc.stop(timeout=20.0) == 0, proc.log()   # mid-update: it re-adapts for s
    WeightStore(path)   # absent, or complete with its history: it loads either way


def test_an_overlong_context_is_rejected_and_never_becomes_a_key(ros, tmp_path):
    path = tmp_path / 'w.yaml'
    client = Client(ros)
    client.target = make_node(ros, path)
    assert ros.spin_until(lambda: len(client.weights))
    client.publish_situation()
    pub = client.pubs['task/context']
    count = len(client.status)
    pub.publish(String(data='b' * (1 << 20)))  # 1 MiB
    assert ros.spin_until(lambda: client.answers(count), 5.0)
    reply = client.answers(count)[0]
    assert reply['status'] == 'rejected' and 'at most 64' in reply['reason'], reply
    assert len(json.dumps(reply)) < 1000
    _, _, _, feedback = trajectories()
    assert client.send_feedback(feedback)['status'] == 'updated'
    assert list(yaml.safe_load(path.read_text())['objects']) == ['leaking_bottle']
    assert path.stat().st_size < 10_000
