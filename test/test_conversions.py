"""Tests of the message conversions and their validation (no ROS context needed)."""

import json
import math

from builtin_interfaces.msg import Duration
from coadapt_ros.nodes import conversions as cv
from coadapt_ros.scene import Obstacle
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

NAMES = ['left_s0', 'left_s1', 'left_e0', 'left_e1', 'left_w0', 'left_w1', 'left_w2']


def _positions(count=5):
    return np.linspace(0.0, 1.0, count)[:, None] * np.arange(1, 8)[None, :] * 0.1


def _manual_msg(names, rows, times):
    msg = JointTrajectory(joint_names=list(names))
    for row, t in zip(rows, times):
        msg.points.append(JointTrajectoryPoint(positions=[float(v) for v in row],
                                               time_from_start=cv.seconds_to_duration(t)))
    return msg


# ---------------------------------------------------------------- trajectories

def test_trajectory_round_trip():
    positions = _positions()
    msg = cv.trajectory_msg(positions, NAMES, 2.0)
    times, back = cv.trajectory_from_msg(msg, NAMES)
    np.testing.assert_allclose(times, np.linspace(0.0, 2.0, 5))
    np.testing.assert_allclose(back, positions)


def test_trajectory_joints_matched_by_name():
    positions = _positions()
    order = [6, 0, 3, 1, 5, 2, 4]
    msg = _manual_msg([NAMES[i] for i in order], positions[:, order], [0, 1, 2, 3, 4])
    _, back = cv.trajectory_from_msg(msg, NAMES)
    np.testing.assert_allclose(back, positions)


def test_trajectory_msg_does_not_modify_input():
    positions = _positions()
    copy = positions.copy()
    cv.trajectory_msg(positions, NAMES, 1.0)
    np.testing.assert_array_equal(positions, copy)


def test_trajectory_explicit_times_and_velocities():
    positions = _positions(3)
    msg = cv.trajectory_msg(positions, NAMES, times=[0.0, 0.5, 1.5],
                            velocities=np.ones((3, 7)))
    times, _ = cv.trajectory_from_msg(msg, NAMES)
    np.testing.assert_allclose(times, [0.0, 0.5, 1.5])
    assert list(msg.points[1].velocities) == [1.0] * 7


@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf])
def test_trajectory_rejects_non_finite(value):
    rows = _positions(3)
    rows[1, 2] = value
    msg = _manual_msg(NAMES, rows, [0, 1, 2])
    with pytest.raises(ValueError, match='NaN or infinite'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_non_finite_velocities():
    msg = cv.trajectory_msg(_positions(2), NAMES, 1.0)
    msg.points[0].velocities = [0.0] * 6 + [math.nan]
    with pytest.raises(ValueError, match='velocities'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_short_velocities():
    msg = cv.trajectory_msg(_positions(2), NAMES, 1.0)
    msg.points[0].velocities = [0.0] * 3
    with pytest.raises(ValueError, match='velocities has 3 values'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_missing_joint():
    msg = _manual_msg(NAMES[:6], _positions(2)[:, :6], [0, 1])
    with pytest.raises(ValueError, match=r"lacks joints \['left_w2'\]"):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_unknown_joint():
    rows = np.hstack([_positions(2), np.zeros((2, 1))])
    msg = _manual_msg(NAMES + ['left_gripper'], rows, [0, 1])
    with pytest.raises(ValueError, match='unknown joints'):
        cv.trajectory_from_msg(msg, NAMES)
    _, back = cv.trajectory_from_msg(msg, NAMES, allow_extra=True)
    np.testing.assert_allclose(back, _positions(2))


def test_trajectory_rejects_duplicated_joint():
    names = NAMES[:6] + ['left_s0']
    msg = _manual_msg(names, _positions(2), [0, 1])
    with pytest.raises(ValueError, match='duplicated joint names'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_no_joint_names():
    msg = JointTrajectory()
    with pytest.raises(ValueError, match='no joint names'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_empty():
    msg = JointTrajectory(joint_names=NAMES)
    with pytest.raises(ValueError, match='no points'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_wrong_point_length():
    msg = cv.trajectory_msg(_positions(3), NAMES, 1.0)
    msg.points[2].positions = [0.0] * 8
    with pytest.raises(ValueError, match='point 2 positions has 8 values for 7 joints'):
        cv.trajectory_from_msg(msg, NAMES)


@pytest.mark.parametrize('times', [[0, 1, 1], [0, 2, 1]])
def test_trajectory_rejects_non_increasing_time(times):
    msg = _manual_msg(NAMES, _positions(3), times)
    with pytest.raises(ValueError, match='not strictly increasing at point 2'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_rejects_negative_time():
    msg = _manual_msg(NAMES, _positions(2), [0, 1])
    msg.points[0].time_from_start = Duration(sec=-1, nanosec=0)
    with pytest.raises(ValueError, match='negative'):
        cv.trajectory_from_msg(msg, NAMES)


def test_trajectory_point_count_checks():
    msg = cv.trajectory_msg(_positions(3), NAMES, 1.0)
    with pytest.raises(ValueError, match='exactly 2'):
        cv.trajectory_from_msg(msg, NAMES, n_points=2)
    with pytest.raises(ValueError, match='at least 4'):
        cv.trajectory_from_msg(msg, NAMES, min_points=4)


def test_trajectory_msg_rejects_bad_input():
    with pytest.raises(ValueError, match=r'shape \(T, 7\)'):
        cv.trajectory_msg(np.zeros((3, 6)), NAMES, 1.0)
    with pytest.raises(ValueError, match='NaN'):
        cv.trajectory_msg(np.full((3, 7), np.nan), NAMES, 1.0)
    with pytest.raises(ValueError, match='duration'):
        cv.trajectory_msg(np.zeros((3, 7)), NAMES, 0.0)
    with pytest.raises(ValueError, match='duration or times'):
        cv.trajectory_msg(np.zeros((3, 7)), NAMES)
    with pytest.raises(ValueError, match='not strictly increasing'):
        cv.trajectory_msg(np.zeros((3, 7)), NAMES, times=[0, 1, 1])
    with pytest.raises(ValueError, match='3 times given for 2 points'):
        cv.trajectory_msg(np.zeros((2, 7)), NAMES, times=[0, 1, 2])
    with pytest.raises(ValueError, match='duplicated'):
        cv.trajectory_msg(np.zeros((2, 7)), ['a'] * 7, 1.0)


def test_start_goal_request():
    start, goal = np.zeros(7), np.arange(7) * 0.1
    msg = cv.task_request_msg(start, goal, NAMES)
    got_start, got_goal = cv.start_goal_from_msg(msg, NAMES)
    np.testing.assert_allclose(got_start, start)
    np.testing.assert_allclose(got_goal, goal)
    msg.points.append(msg.points[0])
    with pytest.raises(ValueError, match='exactly 2'):
        cv.start_goal_from_msg(msg, NAMES)


def test_start_goal_ignores_times():
    msg = _manual_msg(NAMES, _positions(2), [0, 0])
    start, _ = cv.start_goal_from_msg(msg, NAMES)
    np.testing.assert_allclose(start, _positions(2)[0])


def test_std_msg():
    std = np.full((4, 7), 0.01)
    msg = cv.std_msg(std, NAMES, 3.0)
    times, back = cv.trajectory_from_msg(msg, NAMES)
    np.testing.assert_allclose(back, std)
    assert times[-1] == pytest.approx(3.0)
    with pytest.raises(ValueError, match='negative'):
        cv.std_msg(-std, NAMES, 3.0)


def test_durations():
    duration = cv.seconds_to_duration(1.25)
    assert (duration.sec, duration.nanosec) == (1, 250_000_000)
    assert cv.duration_to_seconds(duration) == pytest.approx(1.25)
    with pytest.raises(ValueError):
        cv.seconds_to_duration(-1.0)
    with pytest.raises(ValueError):
        cv.seconds_to_duration(math.nan)


# ---------------------------------------------------------------- joint states

def test_joint_state_positions_by_name_with_extra_joints():
    names = ['right_s0'] + NAMES[::-1]
    msg = JointState(name=names, position=[9.0] + list(np.arange(7.0)[::-1]))
    np.testing.assert_allclose(cv.joint_state_positions(msg, NAMES), np.arange(7.0))


def test_joint_state_validation():
    with pytest.raises(ValueError, match='lacks joints'):
        cv.joint_state_positions(JointState(name=NAMES[:6], position=[0.0] * 6), NAMES)
    with pytest.raises(ValueError, match='values for'):
        cv.joint_state_positions(JointState(name=NAMES, position=[0.0] * 6), NAMES)
    with pytest.raises(ValueError, match='NaN'):
        cv.joint_state_positions(JointState(name=NAMES, position=[math.nan] * 7), NAMES)
    with pytest.raises(ValueError, match='duplicated'):
        cv.joint_state_positions(JointState(name=NAMES + ['left_s0'], position=[0.0] * 8),
                                 NAMES)


def test_joint_state_msg_round_trip():
    msg = cv.joint_state_msg(np.arange(7.0), NAMES, velocities=np.zeros(7))
    np.testing.assert_allclose(cv.joint_state_positions(msg, NAMES), np.arange(7.0))
    assert list(msg.velocity) == [0.0] * 7


# ---------------------------------------------------------------- obstacles

def _sphere(ns='bowl', marker_id=0, center=(0.7, 0.3, -0.05), diameter=0.2, frame='base',
            action=Marker.ADD):
    marker = Marker(ns=ns, id=marker_id, type=Marker.SPHERE, action=action)
    marker.header.frame_id = frame
    marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = center
    marker.scale.x = marker.scale.y = marker.scale.z = diameter
    return marker


def _array(*markers):
    return MarkerArray(markers=list(markers))


def test_marker_to_obstacle():
    (obstacle,) = cv.obstacles_from_markers(_array(_sphere()))
    assert obstacle == Obstacle(center=[0.7, 0.3, -0.05], radius=0.1, kind='bowl')


def test_markers_round_trip():
    obstacles = [Obstacle(center=[0.7, 0.3, -0.05], radius=0.1, kind='bowl'),
                 Obstacle(center=[0.6, 0.1, 0.0], radius=0.05, kind='duck'),
                 Obstacle(center=[0.8, 0.2, 0.0], radius=0.07, kind='bowl')]
    array = cv.obstacle_markers(obstacles)
    assert array.markers[0].action == Marker.DELETEALL
    back = cv.obstacles_from_markers(array)
    assert sorted(back, key=lambda o: (o.kind, o.center[0])) == sorted(
        obstacles, key=lambda o: (o.kind, o.center[0]))


def test_tracker_add_modify_delete():
    tracker = cv.ObstacleTracker()
    tracker.apply(_array(_sphere('bowl', 0), _sphere('bowl', 1, center=(0.6, 0, 0)),
                         _sphere('duck', 0, center=(0.5, 0.2, 0))))
    assert tracker.keys == [('bowl', 0), ('bowl', 1), ('duck', 0)]
    tracker.apply(_array(_sphere('bowl', 1, center=(0.9, 0, 0))))  # MODIFY == ADD
    assert tracker.obstacles[1].center[0] == pytest.approx(0.9)
    tracker.apply(_array(_sphere('bowl', 0, action=Marker.DELETE),
                         _sphere('nothing', 9, action=Marker.DELETE)))
    assert tracker.keys == [('bowl', 1), ('duck', 0)]


def test_tracker_deleteall_with_and_without_ns():
    tracker = cv.ObstacleTracker()
    tracker.apply(_array(_sphere('bowl', 0), _sphere('duck', 0)))
    tracker.apply(_array(Marker(ns='bowl', action=Marker.DELETEALL)))
    assert tracker.keys == [('duck', 0)]
    tracker.apply(_array(Marker(action=Marker.DELETEALL), _sphere('cup', 3)))
    assert tracker.keys == [('cup', 3)]
    tracker.apply(_array(Marker(action=Marker.DELETEALL)))
    assert len(tracker) == 0


def test_tracker_delete_markers_need_no_valid_geometry():
    tracker = cv.ObstacleTracker()
    tracker.apply(_array(_sphere('bowl', 0)))
    delete = Marker(ns='bowl', id=0, action=Marker.DELETE, type=Marker.CUBE)
    delete.header.frame_id = 'world'
    tracker.apply(_array(delete))
    assert len(tracker) == 0


@pytest.mark.parametrize('change, match', [
    (lambda m: setattr(m, 'type', Marker.CUBE), 'only SPHERE'),
    (lambda m: setattr(m.header, 'frame_id', 'world'), "frame 'world'"),
    (lambda m: setattr(m.scale, 'x', 0.0), 'scale.x'),
    (lambda m: setattr(m.scale, 'x', -0.2), 'scale.x'),
    (lambda m: setattr(m.scale, 'x', math.nan), 'scale.x'),
    (lambda m: setattr(m.scale, 'y', 0.5), 'not a sphere'),
    (lambda m: setattr(m.scale, 'x', 50.0), 'radius 25.0 m'),
    (lambda m: setattr(m.pose.position, 'x', math.inf), 'non-finite centre'),
    (lambda m: setattr(m.pose.position, 'x', 500.0), 'from the base'),
    (lambda m: setattr(m, 'ns', ''), 'empty ns'),
    (lambda m: setattr(m, 'action', 1), 'unsupported action'),
])
def test_tracker_rejects_bad_marker_atomically(change, match):
    tracker = cv.ObstacleTracker()
    tracker.apply(_array(_sphere('bowl', 0)))
    bad = _sphere('duck', 1)
    if match not in ('not a sphere',):
        bad.scale.y = bad.scale.z = 0.0  # y, z left at 0 is accepted; isolate the one change
    change(bad)
    with pytest.raises(ValueError, match=match):
        tracker.apply(_array(Marker(action=Marker.DELETEALL), _sphere('cup', 2), bad))
    assert tracker.keys == [('bowl', 0)]  # nothing of the rejected array was applied


def test_tracker_accepted_frames_are_configurable():
    tracker = cv.ObstacleTracker(frames=('world',))
    tracker.apply(_array(_sphere(frame='/world')))
    assert len(tracker) == 1
    with pytest.raises(ValueError, match='accepted frames'):
        tracker.apply(_array(_sphere(frame='base')))


def test_tracker_empty_frame_accepted_by_default():
    assert len(cv.obstacles_from_markers(_array(_sphere(frame='')))) == 1


def test_tracker_max_radius():
    with pytest.raises(ValueError, match='more than'):
        cv.ObstacleTracker(max_radius=0.05).apply(_array(_sphere(diameter=0.2)))
    with pytest.raises(ValueError):
        cv.ObstacleTracker(max_radius=-1.0)


# ---------------------------------------------------------------- JSON

def test_status_json_handles_numpy_and_nan():
    msg = cv.status_msg('ok', value=np.float64(1.5), flags=np.array([True, False]),
                        count=np.int64(3), bad=math.nan, nested={'a': np.arange(2)})
    data = json.loads(msg.data)
    assert data == {'status': 'ok', 'value': 1.5, 'flags': [True, False], 'count': 3,
                    'bad': None, 'nested': {'a': [0, 1]}}


def test_json_from_msg():
    assert cv.json_from_msg(String(data='{"a": 1}')) == {'a': 1}
    with pytest.raises(ValueError, match='not valid JSON'):
        cv.json_from_msg(String(data='{a'))
    with pytest.raises(ValueError, match='JSON object'):
        cv.json_from_msg(String(data='[1, 2]'))


def test_scene_size_and_kind_names_are_bounded():
    from coadapt_ros.nodes.conversions import MAX_MARKERS, ObstacleTracker

    def markers(count, kind='bowl', step=0.1, **kwargs):
        return cv.obstacle_markers([Obstacle(center=[0.6, step * i, 0.2], radius=0.02,
                                             kind=kind) for i in range(count)], **kwargs)
    tracker = ObstacleTracker(max_obstacles=3)
    tracker.apply(markers(3))
    with pytest.raises(ValueError, match='at most 3'):
        tracker.apply(markers(4))
    assert len(tracker) == 3  # unchanged
    with pytest.raises(ValueError, match='markers in one array'):
        ObstacleTracker().apply(markers(MAX_MARKERS + 1, step=0.0, delete_all_first=False))
    with pytest.raises(ValueError, match='at most 64') as error:
        ObstacleTracker().apply(markers(1, kind='k' * (1 << 20)))
    assert len(str(error.value)) < 300


def test_markers_carry_the_body_radius_in_their_text():
    obstacles = [Obstacle(center=[0.7, 0.3, -0.05], radius=0.13, kind='bowl', body_radius=0.1),
                 Obstacle(center=[0.6, 0.1, 0.0], radius=0.1, kind='duck', body_radius=0.07)]
    array = cv.obstacle_markers(obstacles, delete_all_first=False)
    assert [m.text for m in array.markers] == ['body_radius=0.1', 'body_radius=0.07']
    assert [m.scale.x for m in array.markers] == [0.26, 0.2]   # still 2 d_k
    assert cv.obstacles_from_markers(array) == sorted(obstacles, key=lambda o: o.kind)
    # today's markers (no text, or text that is not a body radius) keep working
    plain = _sphere(diameter=0.2)
    plain.text = 'a label'
    (obstacle,) = cv.obstacles_from_markers(_array(plain))
    assert obstacle.radius == 0.1 and obstacle.body_radius == pytest.approx(0.075)
    for text, message in (('body_radius=big', 'must be a number'),
                          ('body_radius=nan', 'non-finite'),
                          ('body_radius=0.2', 'body_radius must be in')):
        bad = _sphere(diameter=0.2)
        bad.text = text
        with pytest.raises(ValueError, match=message):
            cv.obstacles_from_markers(_array(bad))
