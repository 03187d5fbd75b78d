"""Tests of sim_node: joint states, execution, contacts, snapshots, bad input (launch-free)."""

import json
import math
from pathlib import Path
import re
import signal
import time

from builtin_interfaces.msg import Time

from coadapt_ros.nodes import conversions as cv
from coadapt_ros.kinematics import ArmKinematics
from coadapt_ros.nodes.pybullet_sim import ArmSimulator, TOOL_POINT, TrajectoryPlan, write_png
from coadapt_ros.nodes.qos import CLOCK, JOINT_STATES, LATCHED, STATUS, TRAJECTORY
from coadapt_ros.nodes.sim_node import DEFAULT_START, FORCE_SCALE, JOINT_NAMES, SimNode
from coadapt_ros.nodes.sim_commands import stamp_nanoseconds, start_delay
from coadapt_ros.util.resources import share_path
from coadapt_ros.scene import Obstacle
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.time import Time as RclpyTime
from rosgraph_msgs.msg import Clock
from ros_utils import node_process, REPO, ros_fixture, RosHarness  # noqa: F401
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray
import yaml

pytestmark = pytest.mark.ros

BUILT_IN = ('use_sim_time', 'start_type_description_service')  # declared by every Node
GOAL = np.array([0.4, -0.35, 0.1, 1.0, 0.2, 1.0, 0.3])
#: Half way along ``_move(GOAL)`` (the smoothstep is at 0.5 there).
MIDWAY = (np.array(DEFAULT_START) + GOAL) / 2
FOREARM_LINKS = {'left_upper_forearm', 'left_lower_forearm', 'left_wrist'}


class Rig:
    """A sim_node in-process plus a probe node that talks to it."""

    def __init__(self, harness, tmp_path, **params):
        overrides = {'real_time_factor': 5.0, 'snapshot_dir': str(tmp_path), **params}
        self.ros = harness
        self.sim = harness.add(SimNode(context=harness.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()]))
        self.probe = harness.node('probe')
        self.states = harness.collect(self.probe, JointState, 'joint_states', JOINT_STATES)
        self.reports = harness.collect(self.probe, String, 'sim/execution', STATUS)
        self.contacts = harness.collect(self.probe, String, 'sim/contacts', STATUS)
        self.status = harness.collect(self.probe, String, 'sim/status', STATUS)
        self.trajectory_pub = self.probe.create_publisher(JointTrajectory,
                                                          'arm/joint_trajectory', TRAJECTORY)
        self.obstacle_pub = self.probe.create_publisher(MarkerArray, 'scene/obstacles',
                                                        LATCHED)
        self.set_joints_pub = self.probe.create_publisher(JointState, 'sim/set_joints',
                                                          TRAJECTORY)
        assert harness.wait_for_subscribers(self.trajectory_pub)
        assert harness.wait_for_subscribers(self.obstacle_pub)
        assert harness.spin_until(lambda: len(self.states) > 0, 5.0)

    def execute(self, msg, timeout=15.0):
        """Publish a trajectory; return the JSON report of its execution."""
        count = len(self.reports)
        self.trajectory_pub.publish(msg)
        assert self.ros.spin_until(lambda: len(self.reports) > count, timeout), 'no report'
        return json.loads(self.reports.messages[count].data)

    def positions(self):
        """Return the latest published joint positions."""
        return cv.joint_state_positions(self.states.last, JOINT_NAMES)


@pytest.fixture
def rig(ros, tmp_path):
    return Rig(ros, tmp_path)


def _simulator(**kwargs):
    return ArmSimulator(share_path('urdf', 'baxter_left_arm.urdf'),
                        share_path('urdf', 'table.urdf'), JOINT_NAMES, **kwargs)


@pytest.fixture(scope='module')
def forearm_zone():
    """Return a 5 cm safety zone the forearm passes through half way to GOAL (not the tool)."""
    sim = _simulator()
    try:
        sim.reset_joints(MIDWAY)
        center = sim.link_positions()['left_lower_forearm']
    finally:
        sim.close()
    return Obstacle(center=center, radius=0.05, kind='bowl')


def _show(rig, obstacles):
    count = len(rig.status)
    rig.obstacle_pub.publish(cv.obstacle_markers(obstacles))
    assert rig.ros.spin_until(lambda: len(rig.status) > count, 5.0)
    assert json.loads(rig.status.last.data)['status'] == 'obstacles'


def _events(rig):
    return [json.loads(m.data) for m in rig.contacts.messages]


def _rows(goal, start=None, points=11):
    start = np.array(DEFAULT_START) if start is None else start
    s = np.linspace(0.0, 1.0, points)[:, None]
    return start + (np.asarray(goal) - start) * (3 * s ** 2 - 2 * s ** 3)


def _move(goal, duration=1.0, start=None, points=11):
    return cv.trajectory_msg(_rows(goal, start, points), JOINT_NAMES, duration)


def _between(rows, pieces=40):
    """Return the rows (N, 7) and the joint-space lines between them, ``pieces`` per segment."""
    f = np.arange(pieces)[:, None, None] / pieces
    lines = (rows[:-1] + f * (rows[1:] - rows[:-1])).transpose(1, 0, 2).reshape(-1, 7)
    return np.vstack([lines, rows[-1:]])


def test_joint_states_at_the_publish_rate(rig):
    assert rig.ros.spin_until(lambda: len(rig.states) >= 40, timeout=5.0)
    msg = rig.states.last
    assert list(msg.name) == JOINT_NAMES
    np.testing.assert_allclose(msg.position, DEFAULT_START, atol=0.01)
    stamps = np.array([cv.duration_to_seconds(m.header.stamp) for m in rig.states.messages])
    # Stamps come from the 100 Hz timer; the median spacing is robust against load spikes.
    assert np.median(np.diff(stamps)) == pytest.approx(0.01, rel=0.3)


def test_trajectory_reaches_its_final_point(rig):
    report = rig.execute(_move(GOAL, duration=2.0))
    assert report['status'] == 'succeeded', report
    assert report['success'] and not report['collided']
    assert report['contacts'] == report['collisions'] == report['zone_intrusions'] == []
    assert report['final_error'] < 0.02
    rig.ros.settle(rig.sim, rig.probe)  # every joint_states published so far is here
    np.testing.assert_allclose(rig.positions(), GOAL, atol=0.02)


def test_targets_follow_the_plan_between_control_periods(rig):
    # At 5x real time a control period is 20 physics steps: a target held over them would lag.
    report = rig.execute(_move(GOAL, duration=2.0, points=41))
    assert report['status'] == 'succeeded'
    assert report['max_tracking_error'] < 0.001


def test_the_arm_lands_on_the_plan_through_its_corners():
    """A 50 ms dash of s0 at 1.4 rad/s, as an adapted plan may hold: followed within 1 mrad.

    The old command (the step's end with its slope, at Baxter's own torques) lagged such a
    dash by 0.08 rad, enough to put the forearm of the demo into the bowl.
    """
    start = np.array(DEFAULT_START)
    dash = start + np.array([0.07, 0, 0, 0, 0, 0, 0])
    plan = TrajectoryPlan([0.0, 0.3, 0.35, 0.65], np.vstack([start, start, dash, dash]))
    sim = _simulator(time_step=1.0 / 400, force_scale=FORCE_SCALE)
    try:
        sim.reset_joints(start)
        errors = []
        for step in range(320):
            sim.command(*plan.command(step / 400, 1.0 / 400))
            sim.step()
            errors.append(np.max(np.abs(sim.positions() - plan.sample((step + 1) / 400)[0])))
        assert max(errors) < 1e-3  # at the corner, the solver's coupling to e0: 0.65 mrad
        assert np.max(np.abs(sim.efforts()) / sim.effort_limits) < 1.0  # holding: no strain
    finally:
        sim.close()
    with pytest.raises(ValueError, match='step'):
        plan.command(0.0, 0.0)


def test_joints_matched_by_name_and_time_honoured(rig):
    order = [3, 1, 0, 6, 5, 4, 2]
    msg = _move(GOAL, duration=3.0)
    msg.joint_names = [JOINT_NAMES[i] for i in order]
    for point in msg.points:
        point.positions = [point.positions[i] for i in order]
    start = rig.sim.sim_time
    report = rig.execute(msg)
    assert report['status'] == 'succeeded'
    assert report['duration'] == pytest.approx(3.0)
    assert rig.sim.sim_time - start >= 3.0  # simulated time: not finished before 3 s
    np.testing.assert_allclose(rig.positions(), GOAL, atol=0.02)


def test_first_point_later_than_zero_starts_from_current_state(rig):
    msg = cv.trajectory_msg(GOAL[None], JOINT_NAMES, times=[1.5])
    report = rig.execute(msg)
    assert report['status'] == 'succeeded'
    assert report['max_tracking_error'] < 0.05  # interpolated, no jump


def test_start_far_away_is_approached_first_with_start_mode_move(ros, tmp_path):
    rig = Rig(ros, tmp_path, start_mode='move')
    far = GOAL.copy()
    report = rig.execute(_move(DEFAULT_START, start=far, duration=1.0))
    assert report['status'] == 'succeeded'
    assert report['approach_time'] > 0.5


def test_a_first_point_within_start_tolerance_is_not_jumped_to(ros, tmp_path):
    """At 0 s, 0.4 rad from the arm, within start_tolerance: the plan starts at the arm."""
    rig = Rig(ros, tmp_path, start_tolerance=0.5)
    first = rig.positions()
    first[1] += 0.4
    report = rig.execute(cv.trajectory_msg(np.vstack([first, first]), JOINT_NAMES,
                                           times=[0.0, 2.0]))
    assert report['status'] == 'succeeded', report
    # the jump drove the motors to their limit, 100 x the URDF effort limits, 0.38 rad off
    assert report['max_effort_ratio'] < 5.0 and report['max_tracking_error'] < 0.05, report
    np.testing.assert_allclose(rig.positions(), first, atol=0.02)


def test_start_far_away_is_rejected_by_default(rig):
    report = rig.execute(_move(DEFAULT_START, start=GOAL, duration=1.0))
    assert report['status'] == 'rejected' and 'away from the arm' in report['reason']
    assert rig.ros.spin_until(lambda: len(rig.status) > 0, 5.0)
    status = json.loads(rig.status.last.data)
    assert status['status'] == 'rejected' and status['input'] == 'arm/joint_trajectory'


def test_start_mode_move_refuses_a_line_through_a_zone(ros, tmp_path, kin):
    rig = Rig(ros, tmp_path, start_mode='move')
    centre = kin.fk(MIDWAY)  # the tool passes here half way along the joint-space line
    _show(rig, [Obstacle(center=centre, radius=0.05, kind='bowl')])
    report = rig.execute(_move(DEFAULT_START, start=GOAL, duration=1.0))
    assert report['status'] == 'rejected' and "bowl/0's zone" in report['reason'], report
    np.testing.assert_allclose(rig.positions(), DEFAULT_START, atol=0.01)  # it never moved


def test_start_mode_move_checks_the_approach_it_follows_not_the_line(ros, tmp_path, kin):
    """With a first-point velocity the approach is a cubic, not the joint-space line."""
    from coadapt_ros.kinematics import approach_time
    from coadapt_ros.nodes.sim_commands import APPROACH_MIN_DURATION
    rig = Rig(ros, tmp_path, start_mode='move')
    velocity = np.zeros(7)
    velocity[0] = 1.0                                   # s0 arrives moving
    duration = approach_time(np.array(DEFAULT_START), GOAL, rig.sim.sim.velocity_limits, 0.3,
                             APPROACH_MIN_DURATION)
    cubic = TrajectoryPlan([0.0, duration], [DEFAULT_START, GOAL], [np.zeros(7), velocity])
    bulge = kin.fk(cubic.positions_at([0.5 * duration])[0])
    line = kin.fk(np.array(DEFAULT_START) + np.linspace(0, 1, 400)[:, None]
                  * (GOAL - np.array(DEFAULT_START)))
    away = np.min(np.linalg.norm(line - bulge, axis=1))
    assert away > 0.03                                  # the two paths are centimetres apart
    _show(rig, [Obstacle(center=bulge, radius=0.5 * away, kind='bowl')])
    msg = cv.trajectory_msg(GOAL[None], JOINT_NAMES, times=[0.0], velocities=velocity[None])
    report = rig.execute(msg)
    assert report['status'] == 'rejected' and "bowl/0's zone" in report['reason'], report
    np.testing.assert_allclose(rig.positions(), DEFAULT_START, atol=0.01)  # it never moved


def _speeds(rig, since):
    """Return the largest |velocity| / limit over the joint_states since index ``since``."""
    limits = rig.sim.sim.velocity_limits
    ratios = [np.max(np.abs(np.array(m.velocity)) / limits)
              for m in rig.states.messages[since:] if len(m.velocity) == 7]
    return max(ratios)


def test_a_command_over_the_velocity_limits_is_refused(rig):
    """A direct 2 rad jump of e0 in 0.01 s: refused, nothing moves faster than the limits."""
    here = rig.positions()
    jump = here.copy()
    jump[2] += 2.0 if here[2] < 0.5 else -2.0
    since = len(rig.states)
    report = rig.execute(cv.trajectory_msg(np.vstack([here, jump]), JOINT_NAMES,
                                           times=[0.0, 0.01]))
    assert report['status'] == 'rejected' and 'over its limit' in report['reason'], report
    assert 'left_e0' in report['reason']
    assert rig.ros.spin_until(lambda: len(rig.states) > since + 20, 5.0)
    assert _speeds(rig, since) <= 1.05
    np.testing.assert_allclose(rig.positions(), here, atol=0.01)
    # the same jump as the first point later than 0 s: the segment from the arm is too fast
    report = rig.execute(cv.trajectory_msg(jump[None], JOINT_NAMES, times=[0.01]))
    assert report['status'] == 'rejected' and 'current state' in report['reason'], report
    velocity = _move(GOAL, duration=2.0)
    for point in velocity.points:
        point.velocities = [5.0] * 7
    report = rig.execute(velocity)
    assert report['status'] == 'rejected' and 'asks' in report['reason'], report
    since = len(rig.states)
    report = rig.execute(_move(GOAL, duration=2.0))  # within the limits: runs
    assert report['status'] == 'succeeded'
    assert _speeds(rig, since) <= 1.05


def test_plan_extremes_are_those_between_the_points():
    """The cubic through point velocities: its exact peaks, not the points' values."""
    rest = TrajectoryPlan([0.0, 1.0], [[0.0], [1.0]], [[0.0], [0.0]])
    low, high, speed = rest.extremes()
    assert speed[0, 0] == pytest.approx(1.5)              # 1.5 x the mean, mid-way
    assert (low[0, 0], high[0, 0]) == pytest.approx((0.0, 1.0))
    out_and_back = TrajectoryPlan([0.0, 1.0, 2.0], [[0.0], [0.0], [0.5]],
                                  [[1.5], [-1.5], [0.0]])
    low, high, speed = out_and_back.extremes()
    t = np.linspace(0.0, 2.0, 20001)
    dense = out_and_back.positions_at(t)[:, 0]
    assert high.max() == pytest.approx(dense.max(), abs=1e-6) and high[0, 0] > 0.3
    assert low.min() == pytest.approx(dense.min(), abs=1e-6)
    assert speed.max() == pytest.approx(np.max(np.abs(np.gradient(dense, t))), rel=1e-3)
    linear = TrajectoryPlan([0.0, 2.0], [[0.0], [1.0]])
    assert linear.extremes()[2][0, 0] == pytest.approx(0.5)


def test_a_cubic_between_the_points_over_the_limits_is_refused(rig):
    """Point velocities within the limits, the cubic through them not: refused, no motion."""
    here = rig.positions()
    fast = here.copy()
    fast[0] += 1.4 if here[0] < 0.0 else -1.4   # s0: 1.4 rad in 1 s, limit 1.5 rad/s
    since = len(rig.states)
    report = rig.execute(cv.trajectory_msg(np.vstack([here, fast]), JOINT_NAMES,
                                           times=[0.0, 1.0], velocities=np.zeros((2, 7))))
    assert report['status'] == 'rejected', report        # peaks at 2.1 rad/s mid-way
    assert 'cubic' in report['reason'] and 'left_s0' in report['reason'], report
    assert 'over its limit' in report['reason']
    # e1 near its upper limit (2.618), out and back at its velocity limit: 0.4 rad beyond
    near = here.copy()
    near[3] = 2.5
    rig.set_joints_pub.publish(cv.joint_state_msg(near, JOINT_NAMES))
    assert rig.ros.spin_until(lambda: np.allclose(rig.positions(), near, atol=1e-3), 5.0)
    velocities = np.zeros((3, 7))
    velocities[0, 3], velocities[1, 3] = 1.4, -1.4
    report = rig.execute(cv.trajectory_msg(np.vstack([near, near, near]), JOINT_NAMES,
                                           times=[0.0, 1.0, 2.0], velocities=velocities))
    assert report['status'] == 'rejected', report
    assert 'left_e1' in report['reason'] and 'outside' in report['reason'], report
    assert rig.ros.spin_until(lambda: len(rig.states) > since + 20, 5.0)
    assert np.max(rig.positions()[3]) < 2.52
    # the first one's 1.4 rad in 1 s without velocities (linear, 1.4 rad/s): runs
    fast = near.copy()
    fast[0] = fast[0] + 1.4 if near[0] < 0.0 else fast[0] - 1.4
    report = rig.execute(cv.trajectory_msg(np.vstack([near, fast]), JOINT_NAMES,
                                           times=[0.0, 1.0]))
    assert report['status'] == 'succeeded', report


def test_a_huge_scene_is_rejected_and_joint_states_keep_flowing(rig):
    markers = cv.obstacle_markers([Obstacle(center=[0.6 + 1e-4 * i, 0.3, 0.2], radius=0.01,
                                            kind='bowl') for i in range(10_000)],
                                  delete_all_first=False)
    count = len(rig.status)
    rig.obstacle_pub.publish(markers)
    assert rig.ros.spin_until(lambda: len(rig.status) > count, 10.0)
    status = json.loads(rig.status.messages[count].data)
    assert status['status'] == 'rejected' and 'markers' in status['reason']
    too_many = cv.obstacle_markers([Obstacle(center=[0.6, 0.3 - 0.01 * i, 0.2], radius=0.01,
                                             kind='bowl') for i in range(65)])
    rig.obstacle_pub.publish(too_many)
    assert rig.ros.spin_until(lambda: len(rig.status) > count + 1, 10.0)
    status = json.loads(rig.status.messages[count + 1].data)
    assert status['status'] == 'rejected' and 'at most 64' in status['reason']
    since = len(rig.states)
    assert rig.ros.spin_until(lambda: len(rig.states) > since + 10, 5.0)


def test_start_mode_reject(ros, tmp_path):
    rig = Rig(ros, tmp_path, start_mode='reject')
    report = rig.execute(_move(DEFAULT_START, start=GOAL))
    assert report['status'] == 'rejected' and 'sim/set_joints' in report['reason']


def test_tool_point_driven_into_a_zone_collides(rig, kin):
    # The tool passes through the centre of a 8 cm zone half way; it starts and ends outside.
    _show(rig, [Obstacle(center=kin.fk(MIDWAY), radius=0.08, kind='bowl')])
    report = rig.execute(_move(GOAL, duration=1.0))
    assert report['status'] == 'collided' and report['collided'] and not report['success']
    assert 'tool point in bowl/0 zone' in report['reason']
    tool = [c for c in report['collisions'] if c['link'] == TOOL_POINT]
    assert len(tool) == 1 and tool[0]['kind'] == 'bowl' and tool[0]['collision']
    assert tool[0]['min_distance'] < -0.05  # close to the centre: -d_k
    assert all(c in report['contacts'] for c in report['collisions'])
    assert report['min_tool_clearance'][0]['clearance'] == pytest.approx(
        tool[0]['min_distance'])
    assert rig.ros.spin_until(lambda: any(
        e['link'] == TOOL_POINT and e['event'] == 'end' for e in _events(rig)), 2.0)
    begin = next(e for e in _events(rig) if e['link'] == TOOL_POINT)
    assert begin['event'] == 'begin' and begin['object'] == 'obstacle'
    assert begin['ns'] == 'bowl' and begin['id'] == 0
    assert begin['collision'] and begin['zone_intrusion']


def test_forearm_through_a_body_collides(rig, forearm_zone):
    _show(rig, [forearm_zone])
    report = rig.execute(_move(GOAL, duration=1.0))
    assert report['status'] == 'collided' and report['body_links_collide']
    touching = {c['link'] for c in report['body_contacts']}
    assert touching & FOREARM_LINKS and TOOL_POINT not in touching
    assert report['body_contacts'] == report['collisions']
    assert all(c['collision'] and c['zone_intrusion'] and c['min_body_distance'] <= 0.0
               for c in report['body_contacts'])
    assert 'body' in report['reason'] and 'bowl/0' in report['reason']
    assert report['min_tool_clearance'][0]['clearance'] > 0.1


def _above_the_forearm():
    """Return a point 10 cm above the forearm half way along ``_move(GOAL)`` (m, (3,))."""
    sim = _simulator()
    try:
        sim.reset_joints(MIDWAY)
        return sim.link_positions()['left_lower_forearm'] + np.array([0.0, 0.0, 0.1])
    finally:
        sim.close()


def _closest_link(centre, rows):
    """Return the smallest distance (m) of the arm's URDF geometry to ``centre`` over ``rows``."""
    sim = _simulator()
    try:
        sim.set_obstacles({('probe', 0): Obstacle(center=centre, radius=0.001,
                                                  kind='probe', body_radius=0.001)})
        gaps = []
        for q in rows:
            sim.reset_joints(q)
            gaps += [c['body_distance'] for c in sim.contacts(margin=1.0)
                     if c['body_distance'] is not None]
        return min(gaps) + 0.001
    finally:
        sim.close()


def test_a_verified_trajectory_past_an_object_runs_on_the_plan_without_contact(rig, kin):
    """A plan whose collision spheres clear a body by 3 mm is executed as planned, untouched."""
    rows = _rows(GOAL, points=21)
    centre = _above_the_forearm()
    centres, radii = kin.collision_spheres(_between(rows))  # the plan, between its points too
    body = float(np.min(np.linalg.norm(centres - centre, axis=-1) - radii)) - 0.003
    assert body > 0.01
    _show(rig, [Obstacle(center=centre, radius=body + 0.02, kind='bowl', body_radius=body)])
    report = rig.execute(cv.trajectory_msg(rows, JOINT_NAMES, 1.0))
    assert report['status'] == 'succeeded', report['reason']
    assert report['collisions'] == report['body_contacts'] == []
    assert report['max_tracking_error'] < 1e-3
    assert report['max_link_deviation'] < 5e-4 and report['max_tool_deviation'] < 5e-4
    assert report['max_effort_ratio'] < 5.0


def test_a_link_two_millimetres_inside_a_body_is_a_collision(rig):
    """The same plan past a body 2 mm larger than the arm's closest approach: a collision."""
    rows = _rows(GOAL, points=21)
    centre = _above_the_forearm()
    body = _closest_link(centre, _between(rows)) + 0.002
    _show(rig, [Obstacle(center=centre, radius=body + 0.02, kind='bowl', body_radius=body)])
    report = rig.execute(cv.trajectory_msg(rows, JOINT_NAMES, 1.0))
    assert report['status'] == 'collided' and report['collisions'] == report['body_contacts']
    assert {c['link'] for c in report['body_contacts']} & FOREARM_LINKS
    deepest = min(c['min_body_distance'] for c in report['body_contacts'])
    assert deepest == pytest.approx(-0.002, abs=5e-4)


def test_forearm_through_a_zone_is_an_intrusion_not_a_collision(ros, tmp_path,
                                                                forearm_zone):
    rig = Rig(ros, tmp_path, body_links_collide=False)
    _show(rig, [forearm_zone])
    report = rig.execute(_move(GOAL, duration=1.0))
    assert report['status'] == 'succeeded', report['reason']
    assert report['success'] and not report['collided'] and report['collisions'] == []
    intruders = {c['link'] for c in report['zone_intrusions']}
    assert intruders & FOREARM_LINKS and TOOL_POINT not in intruders
    assert all(c['zone_intrusion'] and not c['collision'] and c['min_distance'] < 0.0
               for c in report['zone_intrusions'])
    assert report['contacts'] == report['zone_intrusions']
    assert report['min_tool_clearance'][0]['clearance'] > 0.1
    assert rig.ros.spin_until(lambda: {'begin', 'end'} <= {e['event'] for e in _events(rig)},
                              2.0)
    assert all(e['zone_intrusion'] and not e['collision'] for e in _events(rig))


def test_strict_rule_counts_any_link_in_a_zone(ros, tmp_path, forearm_zone):
    rig = Rig(ros, tmp_path, zone_links_collide=True)
    _show(rig, [forearm_zone])
    report = rig.execute(_move(GOAL, duration=1.0))
    assert report['status'] == 'collided' and report['zone_links_collide']
    assert {c['link'] for c in report['collisions']} & FOREARM_LINKS
    assert report['collisions'] == report['zone_intrusions']
    assert report['min_tool_clearance'][0]['clearance'] > 0.1


def test_step_returns_the_tool_clearance_minima_of_its_physics_steps(kin):
    sim = _simulator()
    try:
        sim.reset_joints(DEFAULT_START)
        sim.command(GOAL, np.zeros(7))
        path = []
        for _ in range(40):
            sim.step()
            path.append(sim.tool_position())
        # A 1 cm zone centred on the path between the 20th and 40th step, away from both ends.
        center = path[29]
        assert min(np.linalg.norm(path[19] - center), np.linalg.norm(path[39] - center)) > 0.02
        sim.set_obstacles({('cup', 0): Obstacle(center=center, radius=0.01, kind='cup')})
        sim.reset_joints(DEFAULT_START)
        sim.command(GOAL, np.zeros(7))
        sim.step(20)
        minima = sim.step(20)
        assert minima[('cup', 0)] == pytest.approx(-0.01, abs=1e-6)
        assert sim.tool_clearances()[('cup', 0)] > 0.01  # the end of the period is outside
        assert not [c for c in sim.contacts() if c['link'] == TOOL_POINT]
        assert [c for c in sim.contacts(tool_clearances=minima) if c['link'] == TOOL_POINT]
    finally:
        sim.close()


def test_tool_point_follows_the_kinematics_with_its_offset():
    offset = (0.01, -0.02, 0.05)
    sim = _simulator(tool_offset=offset)
    try:
        for q in (np.array(DEFAULT_START), GOAL, MIDWAY):
            sim.reset_joints(q)
            np.testing.assert_allclose(sim.tool_position(),
                                       ArmKinematics.baxter_left(offset).fk(q), atol=1e-6)
    finally:
        sim.close()
    for bad in ([0.0, 0.1], [0.0, math.inf, 0.0], 'abc'):
        with pytest.raises(ValueError, match='tool_offset'):
            _simulator(tool_offset=bad)


def test_zone_tolerance_on_the_tool_point(kin):
    sim = _simulator()
    try:
        sim.reset_joints(DEFAULT_START)
        sim.step()
        tool = kin.fk(np.array(DEFAULT_START))
        down = np.array([0.0, 0.0, -0.2])  # the centre 20 cm below the tool (gripper down)
        for inside, expected in ((0.0005, False), (0.002, True)):
            sim.set_obstacles({('cup', 3): Obstacle(center=tool + down, radius=0.2 + inside,
                                                    kind='cup')})
            tool_entries = [c for c in sim.contacts(zone_tolerance=0.001)
                            if c['link'] == TOOL_POINT]
            assert bool(tool_entries) == expected, inside
        assert tool_entries[0]['key'] == ('cup', 3) and tool_entries[0]['collision']
        assert tool_entries[0]['distance'] == pytest.approx(-0.002, abs=1e-6)
    finally:
        sim.close()


def test_obstacle_away_from_the_arm_is_no_contact(rig):
    rig.obstacle_pub.publish(cv.obstacle_markers(
        [Obstacle(center=[0.9, -0.5, -0.05], radius=0.05, kind='cup')]))
    rig.ros.spin_until(lambda: len(rig.status) > 0, 5.0)
    report = rig.execute(_move(GOAL, duration=1.0))
    assert report['status'] == 'succeeded', report['contacts']
    assert report['min_tool_clearance'][0]['clearance'] > 0.0


def test_deleted_obstacle_no_longer_collides(rig):
    tool = rig.sim.sim.tool_position()
    rig.obstacle_pub.publish(cv.obstacle_markers([Obstacle(center=tool, radius=0.08,
                                                           kind='bowl')]))
    rig.ros.spin_until(lambda: len(rig.status) > 0, 5.0)
    rig.obstacle_pub.publish(MarkerArray(markers=[Marker(action=Marker.DELETEALL)]))
    assert rig.ros.spin_until(lambda: len(rig.status) > 1, 5.0)
    assert json.loads(rig.status.last.data)['obstacles'] == []
    assert rig.execute(_move(GOAL, duration=1.0))['status'] == 'succeeded'


def test_contact_with_the_table_is_reported(rig, kin):
    # A tool target 5 cm below the table top, above the table: the table stops the arm.
    q_down, _ = kin.inverse(np.array([0.75, 0.35, -0.15]), np.array(DEFAULT_START))
    q_down = kin.clip(q_down)
    report = rig.execute(_move(q_down, duration=1.5))
    assert report['status'] == 'collided' and report['collided'], report
    table = [c for c in report['collisions'] if c['object'] == 'table']
    assert table and all(c['collision'] and not c['zone_intrusion'] for c in table)
    assert report['zone_intrusions'] == []
    assert 'on table' in report['reason']


def test_bad_inputs_are_rejected_and_the_node_keeps_running(rig):
    bad = _move(GOAL)
    bad.points[3].positions[2] = math.nan
    report = rig.execute(bad)
    assert report['status'] == 'rejected' and 'NaN' in report['reason']
    assert report['start_stamp'] == 0.0 and report['started_at'] is None  # as every report
    beyond = _move(np.array(GOAL) + np.array([0, 0, 0, 5.0, 0, 0, 0]))
    report = rig.execute(beyond)
    assert report['status'] == 'rejected' and 'outside' in report['reason']
    cube = Marker(type=Marker.CUBE, ns='box', action=Marker.ADD)
    cube.scale.x = 0.1
    assert rig.ros.spin_until(lambda: len(rig.status) >= 2, 5.0)  # the two refusals above
    count = len(rig.status)
    rig.obstacle_pub.publish(MarkerArray(markers=[cube]))
    assert rig.ros.spin_until(lambda: len(rig.status) > count, 5.0)
    status = json.loads(rig.status.last.data)
    assert status['status'] == 'rejected' and 'SPHERE' in status['reason']
    rig.set_joints_pub.publish(JointState(name=JOINT_NAMES[:3], position=[0.0] * 3))
    assert rig.ros.spin_until(lambda: len(rig.status) > count + 1, 5.0)
    assert 'lacks joints' in json.loads(rig.status.last.data)['reason']
    assert rig.execute(_move(GOAL))['status'] == 'succeeded'


def test_a_trajectory_over_max_points_is_rejected_unread(ros, tmp_path):
    rig = Rig(ros, tmp_path, max_points=50)
    report = rig.execute(_move(GOAL, points=51))
    assert report['status'] == 'rejected', report
    assert 'has 51 points; at most 50' in report['reason'], report
    assert rig.execute(_move(GOAL, points=50))['status'] == 'succeeded'   # the bound itself


def test_set_joints_teleports_and_reset_returns(rig):
    rig.set_joints_pub.publish(cv.joint_state_msg(GOAL, JOINT_NAMES))
    assert rig.ros.spin_until(lambda: np.allclose(rig.positions(), GOAL, atol=1e-3), 5.0)
    client = rig.probe.create_client(Trigger, 'sim/reset')
    assert rig.ros.call(client, Trigger.Request()).success
    assert rig.ros.spin_until(
        lambda: np.allclose(rig.positions(), DEFAULT_START, atol=1e-3), 5.0)


def test_new_trajectory_preempts_the_running_one(rig):
    count = len(rig.reports)
    rig.trajectory_pub.publish(_move(GOAL, duration=5.0))
    # the second one comes while the first runs: once the arm has left the start
    assert rig.ros.spin_until(
        lambda: not np.allclose(rig.positions(), DEFAULT_START, atol=1e-3), 10.0)
    rig.trajectory_pub.publish(_move(DEFAULT_START, start=rig.positions(), duration=0.5))
    assert rig.ros.spin_until(lambda: len(rig.reports) >= count + 2, 10.0)
    first, second = (json.loads(m.data) for m in rig.reports.messages[count:count + 2])
    assert first['status'] == 'preempted' and 'new trajectory' in first['reason']
    assert second['status'] == 'succeeded'


def _stamped(msg, node, ahead):
    """Return ``msg`` with header.stamp ``ahead`` s from ``node``'s clock (negative: past)."""
    now = node.get_clock().now().nanoseconds
    msg.header.stamp = RclpyTime(nanoseconds=now + int(ahead * 1e9)).to_msg()
    return msg


def _reports(rig, since=0):
    return [json.loads(m.data) for m in rig.reports.messages[since:]]


def test_start_delay_reads_the_stamp_against_the_clock():
    now = 1_700_000_000 * 10 ** 9
    assert start_delay(0, now, 0.25, 30.0) == 0.0                      # zero: start now
    assert start_delay(now - 10 ** 8, now, 0.25, 30.0) == 0.0          # 0.1 s late: now
    assert start_delay(now + 2 * 10 ** 9, now, 0.25, 30.0) == pytest.approx(2.0)
    with pytest.raises(ValueError, match=r'1\.000 s late .*stamp it 0') as late:
        start_delay(now - 10 ** 9, now, 0.25, 30.0)
    assert 'clocks differ' not in str(late.value)
    with pytest.raises(ValueError, match='max_start_delay 30'):
        start_delay(now + 31 * 10 ** 9, now, 0.25, 30.0)
    with pytest.raises(ValueError, match='clocks differ: the stamp looks like simulated time'):
        start_delay(12 * 10 ** 9, now, 0.25, 30.0)                     # sim stamp, system clock
    with pytest.raises(ValueError, match='the stamp looks like system time'):
        start_delay(now, 12 * 10 ** 9, 0.25, 30.0)                     # the other way round
    with pytest.raises(ValueError, match="clock reads 0"):
        start_delay(now, 0, 0.25, 30.0)


def test_a_zero_stamp_starts_on_receipt(rig):
    count = len(rig.reports)
    report = rig.execute(_move(GOAL, duration=1.0))
    assert report['status'] == 'succeeded' and report['start_stamp'] == 0.0
    assert report['started_at'] is not None
    rig.ros.settle(rig.sim, rig.probe)
    assert [r['status'] for r in _reports(rig, count)] == ['succeeded']  # nothing scheduled


def test_a_late_stamp_is_rejected_and_the_arm_does_not_move(rig):
    here = rig.positions()
    since = len(rig.states)
    late_msg = _stamped(_move(GOAL, duration=1.0), rig.sim, -2.0)
    report = rig.execute(late_msg)
    assert report['status'] == 'rejected' and not report['success'], report
    assert report['start_stamp'] == pytest.approx(
        cv.duration_to_seconds(late_msg.header.stamp)) and report['started_at'] is None
    assert 's late' in report['reason'] and 'stamp it 0' in report['reason']
    late = float(re.search(r'([0-9.]+) s late', report['reason']).group(1))
    assert 2.0 <= late < 100.0
    assert 'clocks differ' not in report['reason']
    # a second of simulated time later, every joint_states since shows the arm where it was
    assert rig.ros.spin_until(lambda: len(rig.states) > since + 20, 10.0)
    rig.ros.settle(rig.sim, rig.probe)
    moved = [np.max(np.abs(cv.joint_state_positions(m, JOINT_NAMES) - here))
             for m in rig.states.messages[since:]]
    assert max(moved) < 5e-3


def test_a_stamp_within_late_tolerance_starts_now(ros, tmp_path):
    rig = Rig(ros, tmp_path, late_tolerance=5.0)
    count = len(rig.reports)
    msg = _stamped(_move(GOAL, duration=1.0), rig.sim, -1.0)
    report = rig.execute(msg)
    assert report['status'] == 'succeeded', report
    assert report['start_stamp'] == pytest.approx(cv.duration_to_seconds(msg.header.stamp))
    assert [r['status'] for r in _reports(rig, count)] == ['succeeded']


def _stamp_ns(msg):
    return stamp_nanoseconds(msg.header.stamp)


def test_a_future_stamp_moves_nothing_before_its_time_then_runs(rig):
    count, since = len(rig.reports), len(rig.states)
    msg = _stamped(_move(GOAL, duration=1.0), rig.sim, 2.0)
    rig.trajectory_pub.publish(msg)
    assert rig.ros.spin_until(lambda: len(rig.reports) > count, 10.0)
    scheduled = _reports(rig, count)[0]
    assert scheduled['status'] == 'scheduled' and not scheduled['success'], scheduled
    assert scheduled['start_stamp'] == pytest.approx(cv.duration_to_seconds(msg.header.stamp))
    assert scheduled['started_at'] is None and 0.0 < scheduled['delay'] <= 2.0
    assert rig.ros.spin_until(lambda: len(rig.reports) > count + 1, 30.0)
    report = _reports(rig, count)[1]
    assert report['status'] == 'succeeded' and report['execution'] == scheduled['execution']
    assert report['started_at'] >= scheduled['start_stamp']
    rig.ros.settle(rig.sim, rig.probe)
    # joint_states are stamped with the same clock: before the stamp the arm was at rest
    before = [m for m in rig.states.messages[since:] if _stamp_ns(m) < _stamp_ns(msg)]
    assert before, 'no joint_states before the stamp'
    moved = [np.max(np.abs(cv.joint_state_positions(m, JOINT_NAMES) - DEFAULT_START))
             for m in before]
    assert max(moved) < 5e-3
    np.testing.assert_allclose(rig.positions(), GOAL, atol=0.02)


def test_a_newer_command_replaces_a_pending_one(rig):
    count = len(rig.reports)
    elsewhere = np.array(DEFAULT_START) + np.array([0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    # (stamps seconds ahead: a loaded machine may take a while to deliver them)
    first = _stamped(cv.trajectory_msg(elsewhere[None], JOINT_NAMES, times=[2.0]), rig.sim,
                     5.0)
    rig.trajectory_pub.publish(first)
    assert rig.ros.spin_until(lambda: len(rig.reports) > count, 10.0)
    assert _reports(rig, count)[0]['status'] == 'scheduled'
    rig.trajectory_pub.publish(_stamped(_move(GOAL, duration=1.0), rig.sim, 2.0))
    assert rig.ros.spin_until(lambda: len(rig.reports) >= count + 4, 30.0)
    reports = _reports(rig, count)
    assert [r['status'] for r in reports] == ['scheduled', 'preempted', 'scheduled',
                                              'succeeded'], reports
    replaced, newer = reports[1], reports[2]
    assert replaced['execution'] == reports[0]['execution'] and replaced['started_at'] is None
    assert f"before its start by trajectory {newer['execution']}" in replaced['reason']
    assert reports[3]['execution'] == newer['execution']
    # well past the first one's stamp: it never ran, the arm stays at the newer one's goal
    deadline = _stamp_ns(first) + 2 * 10 ** 9
    assert rig.ros.spin_until(lambda: rig.sim.get_clock().now().nanoseconds > deadline, 20.0)
    rig.ros.settle(rig.sim, rig.probe)
    assert len(rig.reports) == count + 4, _reports(rig, count + 4)
    np.testing.assert_allclose(rig.positions(), GOAL, atol=0.02)


def test_a_scheduled_trajectory_preempts_the_running_one_at_its_stamp(rig):
    """Checked against where the running plan puts the arm at the stamp; that one goes on.

    Until the newer one's stamp, then gives way to it.
    """
    count = len(rig.reports)
    rig.trajectory_pub.publish(_move(GOAL, duration=20.0))  # 4 s of wall-clock time
    assert rig.ros.spin_until(
        lambda: not np.allclose(rig.positions(), DEFAULT_START, atol=1e-3), 10.0)
    # starting at 0 s where the arm is now: in 2 s (10 simulated) the plan is on by more
    # than start_tolerance
    report = rig.execute(_stamped(_move(GOAL, start=rig.positions()), rig.sim, 2.0))
    assert report['status'] == 'rejected' and 'away from the arm' in report['reason'], report
    assert 'at its start time' not in report['reason']  # refused at once
    back = cv.trajectory_msg(np.array(DEFAULT_START)[None], JOINT_NAMES, times=[3.0])
    rig.trajectory_pub.publish(_stamped(back, rig.sim, 2.0))
    assert rig.ros.spin_until(lambda: len(rig.reports) >= count + 4, 30.0)
    scheduled, running, done = _reports(rig, count)[1:4]
    assert scheduled['status'] == 'scheduled', scheduled       # the running one not stopped
    assert running['status'] == 'preempted' and running['execution'] < scheduled['execution']
    assert f"a new trajectory ({scheduled['execution']}, scheduled" in running['reason']
    assert done['status'] == 'succeeded' and done['execution'] == scheduled['execution']
    assert done['started_at'] >= scheduled['start_stamp']
    np.testing.assert_allclose(rig.positions(), DEFAULT_START, atol=0.02)


def test_the_start_is_checked_again_at_its_stamp(ros, tmp_path):
    """Accepted when scheduled (teleport), refused at its stamp (start_mode changed)."""
    rig = Rig(ros, tmp_path, start_mode='teleport')
    count = len(rig.reports)
    rig.trajectory_pub.publish(_stamped(_move(DEFAULT_START, start=GOAL), rig.sim, 3.0))
    assert rig.ros.spin_until(lambda: len(rig.reports) > count, 10.0)
    scheduled = _reports(rig, count)[0]
    assert scheduled['status'] == 'scheduled', scheduled
    assert rig.sim.set_parameters([Parameter('start_mode', value='reject')])[0].successful
    assert rig.ros.spin_until(lambda: len(rig.reports) > count + 1, 30.0)
    report = _reports(rig, count)[1]
    assert report['status'] == 'rejected' and report['execution'] == scheduled['execution']
    assert 'at its start time' in report['reason'] and 'away from the arm' in report['reason']
    np.testing.assert_allclose(rig.positions(), DEFAULT_START, atol=0.01)  # never teleported


def test_a_stamp_far_ahead_is_refused_and_max_start_delay_applies(rig):
    report = rig.execute(_stamped(_move(GOAL), rig.sim, 1000.0))
    assert report['status'] == 'rejected' and 'max_start_delay 30' in report['reason']
    assert 'clock mix-up' in report['reason'] and 'clocks differ' not in report['reason']
    sim_stamped = _move(GOAL)
    sim_stamped.header.stamp = Time(sec=12)  # simulated time, against sim_node's system clock
    report = rig.execute(sim_stamped)
    assert report['status'] == 'rejected' and 'clocks differ' in report['reason'], report
    assert 'use_sim_time' in report['reason']
    # a longer max_start_delay accepts it; a zero-stamp command then replaces it
    assert rig.sim.set_parameters([Parameter('max_start_delay', value=2000.0)])[0].successful
    count = len(rig.reports)
    assert rig.execute(_stamped(_move(GOAL), rig.sim, 1000.0))['status'] == 'scheduled'
    rig.trajectory_pub.publish(_move(GOAL))
    assert rig.ros.spin_until(lambda: len(rig.reports) >= count + 3, 30.0)
    assert [r['status'] for r in _reports(rig, count)] == ['scheduled', 'preempted',
                                                           'succeeded']
    np.testing.assert_allclose(rig.positions(), GOAL, atol=0.02)


def test_stamps_in_simulated_time_under_use_sim_time(ros, tmp_path):
    rig = Rig(ros, tmp_path, publish_clock=True, use_sim_time=True)
    assert ros.spin_until(lambda: rig.sim.get_clock().now().nanoseconds > 0, 10.0)
    wall = _move(GOAL)
    wall.header.stamp = RclpyTime(nanoseconds=time.time_ns()).to_msg()
    report = rig.execute(wall)
    assert report['status'] == 'rejected' and 'clocks differ' in report['reason'], report
    assert "the stamp looks like system time and sim_node's clock like simulated" in (
        report['reason'])
    count = len(rig.reports)
    msg = _stamped(_move(GOAL, duration=1.0), rig.sim, 1.0)  # one simulated second ahead
    rig.trajectory_pub.publish(msg)
    assert rig.ros.spin_until(lambda: len(rig.reports) >= count + 2, 30.0)
    scheduled, report = _reports(rig, count)[:2]
    assert scheduled['status'] == 'scheduled' and report['status'] == 'succeeded', report
    assert report['started_at'] >= cv.duration_to_seconds(msg.header.stamp) - 1e-6


def test_snapshot_writes_a_png(rig, tmp_path):
    rig.obstacle_pub.publish(cv.obstacle_markers(
        [Obstacle(center=[0.7, 0.3, -0.05], radius=0.1, kind='bowl')]))
    rig.ros.spin_until(lambda: len(rig.status) > 0, 5.0)
    client = rig.probe.create_client(Trigger, 'sim/snapshot')
    response = rig.ros.call(client, Trigger.Request(), timeout=10.0)
    assert response.success, response.message
    path = Path(response.message)
    assert path.parent == tmp_path and path.suffix == '.png'
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    width, height = int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')
    assert (width, height) == (640, 480)
    image = rig.sim.sim.render(64, 48)
    assert image.std() > 5.0  # something was rendered, not a blank frame


def test_write_png_leaves_no_partial_file_when_the_disk_is_full(tmp_path):
    """A write that fails part-way (EFBIG under a file-size limit, as ENOSPC): no file."""
    import subprocess
    import sys
    path = tmp_path / 'snapshot.png'
    script = ('import resource, sys, numpy as np\n'
              'from coadapt_ros.nodes.pybullet_sim import write_png\n'
              'resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))\n'
              'noise = np.random.default_rng(0).integers(0, 255, (200, 200, 3), dtype=np.uint8)\n'
              'try:\n'
              '    write_png(sys.argv[1], noise)\n'
              'except OSError as exc:\n'
              '    print(exc.errno)\n')
    done = subprocess.run([sys.executable, '-c', script, str(path)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == '27', done.stderr  # EFBIG
    assert list(tmp_path.iterdir()) == []


def test_write_png_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError, match='shape'):
        write_png(tmp_path / 'x.png', np.zeros((4, 4)))


def test_plan_interpolation():
    plan = TrajectoryPlan([0.0, 1.0, 3.0], np.array([[0.0], [1.0], [3.0]]))
    q, qd = plan.sample(2.0)
    assert q[0] == pytest.approx(2.0) and qd[0] == pytest.approx(1.0)
    q, qd = plan.sample(10.0)
    assert q[0] == pytest.approx(3.0) and qd[0] == 0.0
    spline = TrajectoryPlan([0.0, 1.0], np.array([[0.0], [1.0]]), np.array([[0.0], [0.0]]))
    assert spline.sample(0.5)[0][0] == pytest.approx(0.5)
    assert spline.sample(0.5)[1][0] == pytest.approx(1.5)
    times = [-1.0, 0.0, 0.25, 1.0, 2.0, 2.9, 3.0, 5.0]
    for each in (plan, spline):
        np.testing.assert_allclose(each.positions_at(times),
                                   [each.sample(t)[0] for t in times], atol=1e-12)


def test_bad_parameter_stops_the_node_with_a_clear_message(ros_domain_id):
    with node_process('sim_node', params={'start_mode': 'fly'}) as node:
        assert node.wait(timeout=20.0) == 2
        assert 'start_mode must be one of' in node.log()


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_a_stopped_sim_node_answers_its_running_and_pending_runs(ros_domain_id, sig):
    """Stopped by a signal mid-run: the running and the scheduled runs are each answered."""
    with node_process('sim_node') as node, RosHarness() as harness:
        probe = harness.node('probe')
        reports = harness.collect(probe, String, 'sim/execution', STATUS)
        publisher = probe.create_publisher(JointTrajectory, 'arm/joint_trajectory', TRAJECTORY)
        assert harness.wait_for_subscribers(publisher, timeout=20.0), node.log()
        publisher.publish(cv.trajectory_msg(GOAL[None], JOINT_NAMES, times=[30.0]))
        harness.wait_delivered(publisher)
        assert node.wait_for_log('executing trajectory 1', timeout=20.0), node.log()
        later = cv.trajectory_msg(np.array(DEFAULT_START)[None], JOINT_NAMES, times=[2.0])
        later.header.stamp = RclpyTime(nanoseconds=time.time_ns() + 20 * 10 ** 9).to_msg()
        publisher.publish(later)    # sim_node's clock is system time, as this one
        assert harness.spin_until(lambda: len(reports) > 0, 20.0), node.log()
        assert json.loads(reports.messages[0].data)['status'] == 'scheduled'
        assert node.stop(sig, timeout=20.0) == 0, node.log()
        assert harness.spin_until(lambda: len(reports) >= 3, 10.0), node.log()
        answers = [json.loads(m.data) for m in reports.messages]
    assert [(a['execution'], a['status']) for a in answers] == [
        (2, 'scheduled'), (1, 'preempted'), (2, 'preempted')], answers
    assert answers[1]['reason'] == 'preempted by shutdown'
    assert answers[2]['reason'] == 'preempted before its start by shutdown'


def test_subprocess_survives_a_flood_of_bad_messages(ros_domain_id):
    """500 bad markers and trajectories back to back, then a valid trajectory still runs."""
    params_file = REPO / 'config' / 'sim_node.yaml'
    with node_process('sim_node', params_file=params_file,
                      params={'real_time_factor': 5.0}) as node, RosHarness() as harness:
        probe = harness.node('flooder')
        reports = harness.collect(probe, String, 'sim/execution', STATUS)
        states = harness.collect(probe, JointState, 'joint_states', JOINT_STATES)
        trajectories = probe.create_publisher(JointTrajectory, 'arm/joint_trajectory',
                                              TRAJECTORY)
        obstacles = probe.create_publisher(MarkerArray, 'scene/obstacles', LATCHED)
        assert harness.wait_for_subscribers(trajectories, timeout=20.0), node.log()
        assert harness.wait_for_subscribers(obstacles, timeout=5.0)
        bad_marker = MarkerArray(markers=[Marker(type=Marker.ARROW, ns='x')])
        bad_trajectory = _move(GOAL)
        bad_trajectory.points[1].time_from_start = bad_trajectory.points[0].time_from_start
        for _ in range(500):   # a count, not a time: on a busy core a second sends few
            obstacles.publish(bad_marker)
            trajectories.publish(bad_trajectory)
            harness.executor.spin_once(timeout_sec=0.001)
        assert node.alive, node.log()
        count_before = len(states)
        assert harness.spin_until(lambda: len(states) > count_before + 20, 10.0)
        assert harness.spin_until(lambda: len(reports) > 0, 10.0)
        assert json.loads(reports.messages[0].data)['status'] == 'rejected'
        done = len(reports)
        trajectories.publish(_move(GOAL))
        assert harness.spin_until(
            lambda: any(json.loads(m.data)['status'] == 'succeeded'
                        for m in reports.messages[done:]), 15.0)
        assert node.stop() == 0, node.log()


def test_clock_is_published_and_drives_sim_time(ros, tmp_path):
    rig = Rig(ros, tmp_path, publish_clock=True, use_sim_time=True)
    clock = ros.collect(rig.probe, Clock, '/clock', CLOCK)
    assert ros.spin_until(lambda: len(clock) >= 10 and len(rig.states) >= 10, 5.0)
    times = np.array([cv.duration_to_seconds(m.clock) for m in clock.messages])
    steps = np.diff(times) / 0.05  # rtf 5 / 100 Hz; best-effort /clock may drop a sample
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.all(steps > 0.5)
    stamp = cv.duration_to_seconds(rig.states.last.header.stamp)
    assert stamp <= times[-1] + 1e-9 and stamp < 1e6  # simulated, not wall-clock, stamps
    assert rig.execute(_move(GOAL))['status'] == 'succeeded'


def _declared(node):
    names = [n for n in node.list_parameters([], 0).names if n not in BUILT_IN]
    return {name: node.get_parameter(name).value for name in names}


def test_config_file_lists_every_parameter_with_its_default(ros, tmp_path):
    config = yaml.safe_load((REPO / 'config' / 'sim_node.yaml').read_text())
    values = config['/**']['ros__parameters']
    node = ros.add(SimNode(context=ros.context))
    declared = _declared(node)
    assert set(values) == set(declared)
    for name, value in values.items():
        got = declared[name]
        assert (list(got) if isinstance(got, (list, tuple)) else got) == value, name
        assert node.describe_parameter(name).description, name


def test_execution_measures_the_tool_and_link_deviations_from_the_plan():
    """A lagging wrist shows as tool and link deviations, the largest kept over batches."""
    from coadapt_ros.nodes.sim_reports import Execution

    kin = ArmKinematics.baxter_left()
    execution = Execution(1, None, None, 0.0, False)
    planned = np.array(DEFAULT_START, dtype=float)
    lagging = planned.copy()
    lagging[5] -= 0.05   # w1 behind the plan
    execution.record_step(planned, planned, np.zeros(7))
    execution.record_step(lagging, planned, np.zeros(7))
    execution.record_deviations(kin)
    tool = np.linalg.norm(kin.fk(lagging) - kin.fk(planned))
    links = np.linalg.norm(kin.collision_spheres(lagging)[0]
                           - kin.collision_spheres(planned)[0], axis=-1).max()
    assert execution.max_tool_deviation == pytest.approx(tool) and tool > 0.005
    assert execution.max_link_deviation == pytest.approx(links)
    assert execution.max_tracking_error == pytest.approx(0.05)
    execution.record_step(planned, planned, np.zeros(7))   # a later batch on the plan
    execution.record_deviations(kin)
    assert execution.max_tool_deviation == pytest.approx(tool)
