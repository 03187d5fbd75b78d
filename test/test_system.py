"""The four core nodes together: in one process on one executor, and as separate processes.

The scripted user (``make demo``'s, :class:`coadapt_ros.clients.scripted_user.ScriptedUser`)
publishes the scene, the context and a request, reads the adapted trajectory, corrects it (same
start and goal, passing further to the side) and checks that the weights are learned, persisted
and used (adaptation_node adapts with them and the trajectory changes); then nodes are killed
and restarted.
"""

import json
import signal
import sys

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from coadapt_ros.clients.launch import DemoError
from coadapt_ros.clients.scripted_user import json_of, ScriptedUser
from coadapt_ros.learning import learning_error, weights_from_table, WeightStore
from coadapt_ros.nodes import qos
from coadapt_ros.nodes.adaptation_node import AdaptationNode
from coadapt_ros.nodes.feedback_node import FeedbackNode
from coadapt_ros.nodes.imitation_node import ImitationNode
from coadapt_ros.nodes.learning_node import LearningNode
from coadapt_ros.nodes.state_input import HISTORY_COMING
from coadapt_ros.util.resources import share_path
from coadapt_ros.rewards import RewardWeights
from node_fixtures import BackgroundSpin, positions_of, publish_at_rate, request, scenario
from ros_utils import node_process, RosHarness

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: Shorter trajectories than the default 200 keep each adaptation quick on a shared machine.
N_STEPS = 100


#: The nodes of these tests (no simulator, no recorder).
CORE = ('imitation_node', 'adaptation_node', 'feedback_node', 'learning_node')


def scripted_user(ros):
    """Return the scripted user of ``make demo`` on the harness' executor, for the core nodes."""
    return ScriptedUser(ros.node('user'), ros.executor, nodes=CORE)


def test_the_scripted_user_waits_through_a_refusal_for_a_latched_input_on_its_way(ros):
    """Only that refusal: the history's re-run answers the request; any other one is fatal."""
    user = scripted_user(ros)
    inbox = user.inbox['adaptation/status']
    marks = user.marks()
    inbox(String(data=json.dumps(dict(status='rejected', success=False,
                                      reason=f'refusing to plan: scene/obstacles: '
                                             f'{HISTORY_COMING}'))))
    inbox(String(data=json.dumps(dict(status='converged', success=True, published=False,
                                      imitation_stamp=101.0, trigger='scene'))))
    report, trajectory = user.wait_adaptation((101, 0), marks, timeout=1.0)
    assert report['trigger'] == 'scene' and trajectory is None
    marks = user.marks()
    inbox(String(data=json.dumps(dict(status='rejected', success=False,
                                      reason='refusing to plan: scene/obstacles: 1 volatile '
                                             'publisher(s) but no message received yet'))))
    with pytest.raises(DemoError, match='rejected an input'):
        user.wait_adaptation((101, 0), marks, timeout=1.0)


def test_the_scripted_user_waits_for_an_update_that_outlasts_its_answer_timeout(ros):
    # a checked update takes dozens of adaptations: once learning_node says it is learning,
    # the user waits for it (learn_timeout), not only the 3 s it gives each answer
    from std_msgs.msg import Float64

    fake = ros.node('fake_learner')   # answers as feedback_node and learning_node would
    pubs = {topic: fake.create_publisher(kind, topic, qos.topic_qos(topic)) for topic, kind in
            (('feedback/status', String), ('learning/status', String),
             ('learning/error', Float64), ('reward/weights', String))}
    pending = []

    def taken(msg):
        pubs['feedback/status'].publish(String(data=json.dumps(
            dict(status='accepted', learners=1, readers=['/learning_node']))))
        pubs['learning/status'].publish(String(data=json.dumps(dict(status='learning'))))
        pending.append(fake.create_timer(6.0, finish))

    def finish():
        pending.pop().cancel()
        pubs['learning/status'].publish(String(data=json.dumps(
            dict(status='updated', accepted=True))))
        pubs['learning/error'].publish(Float64(data=0.5))
        pubs['reward/weights'].publish(String(data=json.dumps(dict(objects={}))))
    fake.create_subscription(JointTrajectory, 'feedback/trajectory', taken,
                             qos.topic_qos('feedback/trajectory'))
    user = ScriptedUser(ros.node('user'), ros.executor, nodes=('feedback_node',))
    assert ros.wait_for_subscribers(user.pub['feedback/trajectory'])
    for topic in pubs:
        assert ros.spin_until(lambda t=topic: pubs[t].get_subscription_count() > 0)
    _, start, goal = scenario()
    y = start + np.linspace(0.0, 1.0, 20)[:, None] * (goal - start)
    learned = user.give_feedback(y, np.linspace(0.0, 10.0, 20), timeout=3.0)
    assert learned['status'] == 'updated' and learned['learning_error'] == 0.5, learned


def test_parking_ignores_joint_states_of_other_joints(ros):
    # a gripper (or head) publishing its own joint_states must not end the wait with a
    # ValueError ('lacks joints'); the user waits for the arm's
    from sensor_msgs.msg import JointState
    from coadapt_ros.nodes import conversions

    fake = ros.node('fake_sim')
    states = fake.create_publisher(JointState, 'joint_states', qos.topic_qos('joint_states'))

    def teleport(msg):
        states.publish(conversions.joint_state_msg([0.02], ['left_gripper']))
        states.publish(conversions.joint_state_msg(list(msg.position), list(msg.name)))
    fake.create_subscription(JointState, 'sim/set_joints', teleport,
                             qos.topic_qos('sim/set_joints'))
    user = ScriptedUser(ros.node('user'), ros.executor, nodes=('sim_node',))
    assert ros.wait_for_subscribers(user.pub['sim/set_joints'])
    assert ros.spin_until(lambda: states.get_subscription_count() > 0)
    _, start, _ = scenario()
    user.park(start)   # returns once the arm's joint_states show it there
    assert len(user.inbox['joint_states'].messages) == 2


def corrected(y):
    """Return a correction of ``y`` (T, 7): same start and goal, passing further to the side."""
    s = np.linspace(0.0, 1.0, len(y))[:, None]
    return y + np.sin(np.pi * s) * np.array([0.12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def run_the_loop(user, weights_file):
    """Request, adapt, correct, learn, re-adapt with the learned weights; return the request.

    The checked update re-adapts up to 8 trials before it answers, so a busy machine takes
    tens of seconds.
    """
    user.wait_ready(60.0, progress=lambda line: None)
    scene, start, goal = scenario()
    user.set_scene(scene)
    marks = user.marks()
    imitation = user.request(start, goal)
    first, adapted = user.wait_adaptation(imitation['stamp'], marks)
    assert first['success'] and first['published'], first
    feedback = corrected(adapted)
    learned = user.give_feedback(feedback, imitation['times'], timeout=120.0)
    assert learned['status'] == 'updated' and learned['accepted'], learned
    table = learned['weights']
    assert 'leaking_bottle' in table['objects'] and table == WeightStore(weights_file).table()
    assert user.weights_table() == table
    new = weights_from_table(table, scene.manipulated, scene.obstacle_kinds())
    assert new != RewardWeights.initial(scene.obstacle_kinds())
    # used: adaptation_node adapts with the learned weights, and they change the trajectory
    reply, readapted = user.readapt(imitation['stamp'], new, timeout=90.0)
    assert reply['success'], reply
    assert RewardWeights.from_dict(reply['weights']) == new
    assert np.max(np.abs(readapted - adapted)) > 1e-3
    assert learning_error(feedback, readapted) < learning_error(feedback, adapted)  # towards it
    return start, goal, imitation


def test_in_one_process_on_one_executor(ros_domain_id, tmp_path):
    weights_file = tmp_path / 'weights.yaml'
    with RosHarness(multithreaded=True) as ros:
        ctx = ros.context
        ros.add(ImitationNode(context=ctx, parameter_overrides=[
            Parameter('n_steps', value=N_STEPS)]))
        ros.add(AdaptationNode(context=ctx, parameter_overrides=[
            Parameter('time_limit', value=60.0)]))
        ros.add(FeedbackNode(context=ctx))
        ros.add(LearningNode(context=ctx, parameter_overrides=[
            Parameter('weights_file', value=str(weights_file))]))
        user = scripted_user(ros)
        accepted = ros.collect(user.node, JointTrajectory, 'feedback/accepted', qos.TRAJECTORY)
        run_the_loop(user, weights_file)
        assert len(accepted) == 1 and len(positions_of(accepted.last)[0]) == 200


def _processes(weights_file):
    """Return the NodeProcess of each core node, configured from config/ plus overrides."""
    def proc(name, **params):
        return node_process(name, params_file=share_path('config', f'{name}.yaml'),
                            params=params)
    return {'imitation_node': proc('imitation_node', n_steps=N_STEPS),
            'adaptation_node': proc('adaptation_node', time_limit=60.0),
            'feedback_node': proc('feedback_node'),
            'learning_node': proc('learning_node', weights_file=str(weights_file))}


def test_as_separate_processes_with_kills_restarts_and_a_flood(ros_domain_id, tmp_path):
    weights_file = tmp_path / 'weights.yaml'
    procs = _processes(weights_file)
    killed = []
    with RosHarness(multithreaded=True) as ros:
        try:
            for proc in procs.values():
                proc.start()
            for proc in procs.values():
                assert proc.wait_for_log('ready', timeout=60.0), proc.log()
            user = scripted_user(ros)
            start, goal, imitation = run_the_loop(user, weights_file)
            learned = user.weights_table()

            # kill -9 the learner and the adapter; restarted, they get every latched input
            # back, the learner republishes the weights and the adapter adapts on its own
            for name in ('learning_node', 'adaptation_node'):
                procs[name].process.send_signal(signal.SIGKILL)
                procs[name].process.wait(timeout=10.0)
                killed.append(procs[name])
            marks = user.marks()
            procs.update({k: v for k, v in _processes(weights_file).items()
                          if k in ('learning_node', 'adaptation_node')})
            procs['learning_node'].start()
            procs['adaptation_node'].start()
            for name in ('learning_node', 'adaptation_node'):
                assert procs[name].wait_for_log('ready', timeout=60.0), procs[name].log()
            assert ros.spin_until(
                lambda: user.inbox['reward/weights'].since(marks['reward/weights']), 60.0)
            assert user.weights_table() == learned
            again, _ = user.wait_adaptation(imitation['stamp'], marks)
            assert again['success'], again

            # a 1 kHz flood of garbage on the user-facing inputs; then it still works
            bad = request(start, goal)
            bad.points[1].positions[0] = float('nan')
            last = request(start, goal)  # the flood's last feedback: one it answers apart
            last.points[1].positions[0] = float('inf')
            feedback_mark = user.inbox['feedback/status'].mark()
            with BackgroundSpin(ros):
                publish_at_rate(user.pub['task/request'], [bad] * 500, rate=1000.0)
                publish_at_rate(user.pub['feedback/trajectory'], [bad] * 499 + [last],
                                rate=1000.0)
            marks = user.marks()
            # the request queues behind the flood: answered, the flood of requests is done
            imitation = user.request(start, goal, strict=False)
            assert user.wait_adaptation(imitation['stamp'], marks)[0]['success']
            assert ros.spin_until(lambda: any(  # and the feedback node got through its flood
                'infinite' in (json_of(msg).get('reason') or '')
                for msg in user.inbox['feedback/status'].since(feedback_mark)), 60.0)
            assert all(p.alive for p in procs.values()), {n: p.log() for n, p in procs.items()}
        except BaseException:
            for proc in [*killed, *procs.values()]:
                sys.stderr.write(f'--- log of {proc.name} ---\n{proc.log()}\n')
            raise
        finally:
            codes = {name: proc.stop() for name, proc in procs.items()}
            for proc in [*procs.values(), *killed]:
                proc.close()
    assert codes == {name: 0 for name in procs}, codes
