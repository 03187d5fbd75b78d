"""Convert between the ROS messages of the contract and the numpy arrays of the core.

Every ``*_from_msg`` function validates its message completely and raises ValueError with a
message naming the problem, so a node can log it, report it on its status topic and keep running.
Nothing here keeps ROS state except :class:`ObstacleTracker`, which applies MarkerArrays the way
RViz does (ADD/MODIFY, DELETE, DELETEALL, in message order).

Only message packages are imported (no rclpy), so these functions are usable and testable
without a ROS context.
"""

import json
import math

from builtin_interfaces.msg import Duration
from coadapt_ros.util.jsonable import to_plain
from coadapt_ros.learning import check_context_name
from coadapt_ros.scene import MAX_RADIUS, Obstacle
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

#: Frames accepted for obstacle markers by default: Baxter's base frame, or none at all.
BASE_FRAMES = ('base', '')
#: Largest obstacle radius accepted by default (m): the scene's limit.
MAX_OBSTACLE_RADIUS = MAX_RADIUS
#: Most obstacles a scene may hold (a planner and a simulator stall on thousands).
MAX_OBSTACLES = 64
#: Most markers one MarkerArray may carry (DELETEs included).
MAX_MARKERS = 1024

_ACTION_NAMES = {Marker.ADD: 'ADD', Marker.DELETE: 'DELETE', Marker.DELETEALL: 'DELETEALL'}


# --------------------------------------------------------------------------------------------
# Durations
# --------------------------------------------------------------------------------------------

def duration_to_seconds(duration):
    """Return a ``builtin_interfaces/Duration`` (or Time) as float seconds."""
    return duration.sec + duration.nanosec * 1e-9


def seconds_to_duration(seconds):
    """Return a ``builtin_interfaces/Duration`` for ``seconds`` (finite, >= 0)."""
    seconds = float(seconds)
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f'a duration must be finite and >= 0 s, got {seconds!r}')
    total_ns = int(round(seconds * 1e9))
    return Duration(sec=total_ns // 1_000_000_000, nanosec=total_ns % 1_000_000_000)


# --------------------------------------------------------------------------------------------
# Joint names
# --------------------------------------------------------------------------------------------

def _check_names(names, what):
    """Raise ValueError if ``names`` is empty or holds duplicates or empty strings."""
    names = list(names)
    if not names:
        raise ValueError(f'{what} has no joint names')
    if any(not name for name in names):
        raise ValueError(f'{what} has an empty joint name')
    duplicated = sorted({name for name in names if names.count(name) > 1})
    if duplicated:
        raise ValueError(f'{what} has duplicated joint names: {duplicated}')
    return names


def _column_order(msg_names, joint_names, what, allow_extra):
    """Return, for each of ``joint_names``, its index in ``msg_names``.

    Raises ValueError naming missing, duplicated or (unless ``allow_extra``) unknown joints.
    """
    msg_names = _check_names(msg_names, what)
    joint_names = list(joint_names)
    missing = [name for name in joint_names if name not in msg_names]
    if missing:
        raise ValueError(f'{what} lacks joints {missing} (has {msg_names})')
    unknown = [name for name in msg_names if name not in joint_names]
    if unknown and not allow_extra:
        raise ValueError(f'{what} has unknown joints {unknown} (expected {joint_names})')
    return [msg_names.index(name) for name in joint_names]


def _finite_vector(values, length, what):
    """Return ``values`` as a float array of ``length`` entries, all finite, or raise."""
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.size != length:
        raise ValueError(f'{what} has {array.size} values for {length} joints')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{what} holds NaN or infinite values: {array.tolist()}')
    return array


# --------------------------------------------------------------------------------------------
# JointTrajectory
# --------------------------------------------------------------------------------------------

def trajectory_from_msg(msg, joint_names, *, allow_extra=False, min_points=1,
                        n_points=None, increasing_time=True, max_points=None):
    """Return the times and joint positions of a JointTrajectory, columns ordered by name.

    Parameters
    ----------
    msg : trajectory_msgs.msg.JointTrajectory
        The message; its joints may come in any order.
    joint_names : sequence of str, length J
        The joints wanted, in the order of the returned columns.
    allow_extra : bool
        Accept (and drop) joints that are not in ``joint_names``; otherwise they are an error.
    min_points : int
        Fewest points accepted.
    n_points : int or None
        Exact number of points required, if given.
    increasing_time : bool
        Require ``time_from_start`` >= 0 and strictly increasing.
    max_points : int or None
        Most points accepted, if given (checked before any point is read).

    Returns
    -------
    times : ndarray, shape (T,)
        ``time_from_start`` of each point in seconds.
    positions : ndarray, shape (T, J)
        Joint positions (rad).

    Raises
    ------
    ValueError
        For empty, wrongly sized, non-finite or badly timed points, and for missing,
        unknown or duplicated joint names.
    """
    order = _column_order(msg.joint_names, joint_names, 'the trajectory', allow_extra)
    n_msg_joints = len(msg.joint_names)
    count = len(msg.points)
    if count == 0:
        raise ValueError('the trajectory has no points')
    if n_points is not None and count != n_points:
        raise ValueError(f'the trajectory has {count} points, expected exactly {n_points}')
    if count < min_points:
        raise ValueError(f'the trajectory has {count} points, expected at least {min_points}')
    if max_points is not None and count > max_points:
        raise ValueError(f'the trajectory has {count} points; at most {max_points} are '
                         'accepted')
    times = np.empty(count)
    positions = np.empty((count, len(order)))
    for index, point in enumerate(msg.points):
        row = _finite_vector(point.positions, n_msg_joints, f'point {index} positions')
        for field in ('velocities', 'accelerations', 'effort'):
            values = getattr(point, field)
            if len(values):  # optional, but when present must be complete and finite
                _finite_vector(values, n_msg_joints, f'point {index} {field}')
        positions[index] = row[order]
        times[index] = duration_to_seconds(point.time_from_start)
    if increasing_time:
        _check_times(times)
    return times, positions


def _check_times(times):
    """Raise ValueError unless ``times`` is >= 0 and strictly increasing."""
    if times[0] < 0.0:
        raise ValueError(f'time_from_start of point 0 is negative ({times[0]} s)')
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        bad = int(np.argmax(steps <= 0.0)) + 1
        raise ValueError(f'time_from_start is not strictly increasing at point {bad} '
                         f'({times[bad - 1]} s then {times[bad]} s)')


def start_goal_from_msg(msg, joint_names):
    """Return the start and goal of a ``task/request`` (a JointTrajectory of exactly 2 points).

    Parameters
    ----------
    msg : trajectory_msgs.msg.JointTrajectory
        Two points: start and goal; their times are not used.
    joint_names : sequence of str, length J

    Returns
    -------
    start, goal : ndarray, shape (J,)
    """
    _, positions = trajectory_from_msg(msg, joint_names, n_points=2, increasing_time=False)
    return positions[0].copy(), positions[1].copy()


def _times_for(count, duration, times):
    """Return point times (T,) from explicit ``times`` or an even spread over ``duration``."""
    if times is not None:
        times = np.asarray(times, dtype=float).reshape(-1)
        if times.size != count:
            raise ValueError(f'{times.size} times given for {count} points')
        if not np.all(np.isfinite(times)):
            raise ValueError('times hold NaN or infinite values')
        _check_times(times)
        return times
    if duration is None:
        raise ValueError('give either duration or times')
    duration = float(duration)
    if not math.isfinite(duration) or duration <= 0.0:
        raise ValueError(f'duration must be finite and > 0 s, got {duration!r}')
    if count == 1:
        return np.array([duration])
    return np.linspace(0.0, duration, count)


def _rows(values, joint_names, what):
    """Return ``values`` as a finite (T, J) float array matching ``joint_names``, or raise."""
    array = np.array(values, dtype=float)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[0] == 0 or array.shape[1] != len(joint_names):
        raise ValueError(f'{what} must have shape (T, {len(joint_names)}) with T >= 1, '
                         f'got {np.shape(values)}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{what} hold NaN or infinite values')
    return array


def trajectory_msg(positions, joint_names, duration=None, *, times=None, velocities=None,
                   frame_id='', stamp=None):
    """Build a JointTrajectory from joint positions.

    Parameters
    ----------
    positions : array_like, shape (T, J)
        Joint positions (rad), one row per point.
    joint_names : sequence of str, length J
    duration : float, optional
        Total duration (s); the points are spread evenly over [0, duration].
    times : array_like, shape (T,), optional
        Explicit ``time_from_start`` of each point (s); overrides ``duration``.
    velocities : array_like, shape (T, J), optional
        Joint velocities to include.
    frame_id : str
        ``header.frame_id``.
    stamp : builtin_interfaces.msg.Time, optional
        ``header.stamp`` (zero, i.e. "start now", when omitted).

    Returns
    -------
    trajectory_msgs.msg.JointTrajectory
    """
    joint_names = _check_names(joint_names, 'joint_names')
    positions = _rows(positions, joint_names, 'positions')
    times = _times_for(positions.shape[0], duration, times)
    if velocities is not None:
        velocities = _rows(velocities, joint_names, 'velocities')
        if velocities.shape != positions.shape:
            raise ValueError(f'velocities have shape {velocities.shape}, '
                             f'positions {positions.shape}')
    msg = JointTrajectory()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.joint_names = list(joint_names)
    for index, row in enumerate(positions):
        point = JointTrajectoryPoint()
        point.positions = row.tolist()
        if velocities is not None:
            point.velocities = velocities[index].tolist()
        point.time_from_start = seconds_to_duration(times[index])
        msg.points.append(point)
    return msg


def std_msg(std, joint_names, duration=None, *, times=None, frame_id='', stamp=None):
    """Build the ``imitation/std`` JointTrajectory: per-joint standard deviations as positions.

    Parameters
    ----------
    std : array_like, shape (T, J)
        Standard deviation of each joint at each point (rad), >= 0.
    joint_names : sequence of str, length J
    duration, times, frame_id, stamp
        As in :func:`trajectory_msg` (use the same times as the mean trajectory).

    Returns
    -------
    trajectory_msgs.msg.JointTrajectory
    """
    std_rows = _rows(std, joint_names, 'std')
    if np.any(std_rows < 0.0):
        raise ValueError('std holds negative values')
    return trajectory_msg(std_rows, joint_names, duration, times=times, frame_id=frame_id,
                          stamp=stamp)


def task_request_msg(start, goal, joint_names):
    """Build a ``task/request``: a JointTrajectory of two points, start then goal.

    Parameters
    ----------
    start, goal : array_like, shape (J,)
    joint_names : sequence of str, length J

    Returns
    -------
    trajectory_msgs.msg.JointTrajectory
    """
    rows = np.vstack([np.asarray(start, dtype=float).reshape(1, -1),
                      np.asarray(goal, dtype=float).reshape(1, -1)])
    return trajectory_msg(rows, joint_names, times=[0.0, 1.0])


# --------------------------------------------------------------------------------------------
# JointState
# --------------------------------------------------------------------------------------------

def joint_state_positions(msg, joint_names):
    """Return the positions of ``joint_names`` from a JointState (other joints are ignored).

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
    joint_names : sequence of str, length J

    Returns
    -------
    ndarray, shape (J,)
    """
    return _joint_state_values(msg, msg.position, joint_names, 'positions')


def joint_state_velocities(msg, joint_names):
    """Return the velocities of ``joint_names`` from a JointState, or None if it has none.

    An empty ``velocity`` (a driver that does not measure them) gives None; a ``velocity``
    that does not match ``name`` or holds NaN or inf is an error, never "no velocities".

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
    joint_names : sequence of str, length J

    Returns
    -------
    ndarray, shape (J,), or None
    """
    if not len(msg.velocity):
        return None
    return _joint_state_values(msg, msg.velocity, joint_names, 'velocities')


def _joint_state_values(msg, values, joint_names, field):
    """Return ``values`` (one per ``msg.name``, finite) of ``joint_names``, in their order."""
    order = _column_order(msg.name, joint_names, 'the joint state', allow_extra=True)
    return _finite_vector(values, len(msg.name), f'the joint state {field}')[order]


def joint_state_msg(positions, joint_names, *, velocities=None, stamp=None, frame_id=''):
    """Build a JointState.

    Parameters
    ----------
    positions : array_like, shape (J,)
    joint_names : sequence of str, length J
    velocities : array_like, shape (J,), optional
    stamp : builtin_interfaces.msg.Time, optional
    frame_id : str

    Returns
    -------
    sensor_msgs.msg.JointState
    """
    joint_names = _check_names(joint_names, 'joint_names')
    msg = JointState()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.name = list(joint_names)
    msg.position = _finite_vector(positions, len(joint_names), 'positions').tolist()
    if velocities is not None:
        msg.velocity = _finite_vector(velocities, len(joint_names), 'velocities').tolist()
    return msg


# --------------------------------------------------------------------------------------------
# Obstacles as MarkerArray
# --------------------------------------------------------------------------------------------

def _normalise_frame(frame_id):
    """Return ``frame_id`` without a leading slash (ROS 1 style '/base' means 'base')."""
    return frame_id[1:] if frame_id.startswith('/') else frame_id


def _marker_label(marker):
    """Return a short description of a marker for error messages."""
    ns = marker.ns if len(marker.ns) <= 40 else marker.ns[:40] + '...'
    return f'marker (ns={ns!r}, id={marker.id})'


#: How a marker's ``text`` carries the object's body radius (m), e.g. ``'body_radius=0.1'``.
BODY_RADIUS_KEY = 'body_radius'


def _body_radius(marker, label):
    """Return the ``body_radius=<m>`` a marker's text carries, or None (the default body)."""
    for token in marker.text.replace(';', ' ').replace(',', ' ').split():
        key, sep, value = token.partition('=')
        if sep and key.strip() == BODY_RADIUS_KEY:
            try:
                body = float(value)
            except ValueError:
                raise ValueError(f'{label} has text {marker.text!r}: {BODY_RADIUS_KEY} must be '
                                 'a number of metres') from None
            if not math.isfinite(body):
                raise ValueError(f'{label} has a non-finite {BODY_RADIUS_KEY} {value!r}')
            return body
    return None


def obstacle_from_marker(marker, *, frames=BASE_FRAMES, max_radius=MAX_OBSTACLE_RADIUS):
    """Return the Obstacle described by an ADD/MODIFY SPHERE marker.

    Parameters
    ----------
    marker : visualization_msgs.msg.Marker
        ``ns`` is the obstacle kind, ``pose.position`` the centre, ``scale.x`` the diameter
        ``2 d_k`` of the tool's safety sphere (``scale.y`` and ``scale.z`` must be 0 or equal to
        ``scale.x``). The object's body radius rides in ``text`` as ``body_radius=<m>``
        (RViz does not draw the text of a SPHERE); without it (today's markers, any other
        text) the body takes the default of :class:`~coadapt_ros.scene.Obstacle`,
        ``DEFAULT_BODY_SHARE * d_k``.
    frames : sequence of str
        Accepted ``header.frame_id`` values (a leading '/' is ignored).
    max_radius : float
        Largest radius accepted (m).

    Returns
    -------
    coadapt_ros.scene.Obstacle
    """
    label = _marker_label(marker)
    if marker.type != Marker.SPHERE:
        raise ValueError(f'{label} has type {marker.type}; only SPHERE ({Marker.SPHERE}) '
                         'markers describe obstacles')
    frame = _normalise_frame(marker.header.frame_id)
    accepted = [_normalise_frame(f) for f in frames]
    if frame not in accepted:
        raise ValueError(f'{label} is in frame {marker.header.frame_id!r}; accepted frames: '
                         f'{accepted} (no TF lookup is done)')
    if not marker.ns:
        raise ValueError(f'{label} has an empty ns; ns names the obstacle kind')
    check_context_name(marker.ns, f'{label}: ns (the obstacle kind)')
    position = marker.pose.position
    center = np.array([position.x, position.y, position.z])
    if not np.all(np.isfinite(center)):
        raise ValueError(f'{label} has a non-finite centre {center.tolist()}')
    diameter = marker.scale.x
    if not math.isfinite(diameter) or diameter <= 0.0:
        raise ValueError(f'{label} has scale.x = {diameter!r}; it must be the (positive) '
                         'diameter 2*d_k')
    for axis in ('y', 'z'):
        other = getattr(marker.scale, axis)
        if other != 0.0 and not math.isclose(other, diameter, rel_tol=1e-6, abs_tol=1e-9):
            raise ValueError(f'{label} is not a sphere: scale.x = {diameter}, '
                             f'scale.{axis} = {other}')
    radius = 0.5 * diameter
    if radius > max_radius:
        raise ValueError(f'{label} has radius {radius} m, more than the {max_radius} m allowed')
    body = _body_radius(marker, label)
    try:  # the scene checks the rest (e.g. a centre far from the base, the body's size)
        return Obstacle(center=center, radius=radius, kind=marker.ns, body_radius=body)
    except ValueError as exc:
        raise ValueError(f'{label}: {exc}') from None


class ObstacleTracker:
    """The current obstacle set, kept in step with MarkerArray messages as RViz would.

    Markers are keyed by ``(ns, id)``. A MarkerArray is applied in order: ADD/MODIFY sets a
    key, DELETE removes it (unknown keys are ignored), DELETEALL removes every key (or those of
    its ``ns`` when ``ns`` is not empty). An array with any invalid marker is rejected as a
    whole and leaves the set unchanged, so planning never runs on a half-applied scene.
    ``lifetime`` and ``frame_locked`` are ignored: obstacles stay until deleted.

    Parameters
    ----------
    frames : sequence of str
        Accepted ``header.frame_id`` values for ADD markers.
    max_radius : float
        Largest radius accepted (m).
    max_obstacles : int
        Most obstacles the set may hold; an array that would leave more is rejected whole,
        as is one with more than :data:`MAX_MARKERS` markers.
    """

    def __init__(self, frames=BASE_FRAMES, max_radius=MAX_OBSTACLE_RADIUS,
                 max_obstacles=MAX_OBSTACLES):
        if not math.isfinite(max_radius) or max_radius <= 0.0:
            raise ValueError(f'max_radius must be finite and > 0, got {max_radius!r}')
        if int(max_obstacles) < 1:
            raise ValueError(f'max_obstacles must be >= 1, got {max_obstacles!r}')
        self.frames = tuple(frames)
        self.max_radius = float(max_radius)
        self.max_obstacles = int(max_obstacles)
        self._obstacles = {}

    def apply(self, marker_array):
        """Apply a MarkerArray; return the obstacles after it (see :attr:`obstacles`).

        Raises
        ------
        ValueError
            If any marker is invalid; nothing is applied then.
        """
        if len(marker_array.markers) > MAX_MARKERS:
            raise ValueError(f'{len(marker_array.markers)} markers in one array; at most '
                             f'{MAX_MARKERS} are accepted')
        updated = dict(self._obstacles)
        for marker in marker_array.markers:
            self._apply_marker(updated, marker)
        if len(updated) > self.max_obstacles:
            raise ValueError(f'the scene would hold {len(updated)} obstacles; at most '
                             f'{self.max_obstacles} are accepted (max_obstacles)')
        self._obstacles = updated
        return self.obstacles

    def _apply_marker(self, obstacles, marker):
        """Apply one marker to the dict ``obstacles`` (modified in place: it is a copy)."""
        key = (marker.ns, marker.id)
        if marker.action == Marker.ADD:
            obstacles[key] = obstacle_from_marker(marker, frames=self.frames,
                                                  max_radius=self.max_radius)
        elif marker.action == Marker.DELETE:
            obstacles.pop(key, None)
        elif marker.action == Marker.DELETEALL:
            for old in [k for k in obstacles if not marker.ns or k[0] == marker.ns]:
                del obstacles[old]
        else:
            raise ValueError(f'{_marker_label(marker)} has unsupported action {marker.action}'
                             f' (supported: {_ACTION_NAMES})')

    def clear(self):
        """Forget every obstacle."""
        self._obstacles = {}

    @property
    def obstacles(self):
        """Return the current obstacles as a list sorted by (ns, id)."""
        return [self._obstacles[key] for key in sorted(self._obstacles)]

    @property
    def keys(self):
        """Return the (ns, id) keys of the current obstacles, sorted."""
        return sorted(self._obstacles)

    def __len__(self):
        """Return the number of current obstacles."""
        return len(self._obstacles)


def obstacles_from_markers(marker_array, *, frames=BASE_FRAMES,
                           max_radius=MAX_OBSTACLE_RADIUS):
    """Return the obstacles a MarkerArray describes on its own (applied to an empty scene).

    Parameters
    ----------
    marker_array : visualization_msgs.msg.MarkerArray
    frames : sequence of str
    max_radius : float

    Returns
    -------
    list of coadapt_ros.scene.Obstacle
        Sorted by (ns, id).
    """
    return ObstacleTracker(frames, max_radius).apply(marker_array)


def obstacle_markers(obstacles, *, frame_id='base', stamp=None, delete_all_first=True,
                     rgba=(0.9, 0.2, 0.2, 0.6)):
    """Build a MarkerArray of SPHERE markers for ``obstacles``.

    Parameters
    ----------
    obstacles : sequence of coadapt_ros.scene.Obstacle
        Each with ``center`` (3,), ``radius`` and ``kind``.
    frame_id : str
    stamp : builtin_interfaces.msg.Time, optional
    delete_all_first : bool
        Start with a DELETEALL marker, so the array replaces the whole scene.
    rgba : tuple of 4 float
        Marker colour.

    Returns
    -------
    visualization_msgs.msg.MarkerArray
        Marker ids count from 0 within each kind; ``scale`` is ``2 d_k``, ``text`` carries
        the body radius as ``body_radius=<m>`` (recorded in bags with the marker).
    """
    array = MarkerArray()
    if delete_all_first:
        array.markers.append(Marker(action=Marker.DELETEALL))
    counts = {}
    for obstacle in obstacles:
        marker = Marker(type=Marker.SPHERE, action=Marker.ADD, ns=str(obstacle.kind))
        marker.id = counts.get(marker.ns, 0)
        counts[marker.ns] = marker.id + 1
        marker.header.frame_id = frame_id
        if stamp is not None:
            marker.header.stamp = stamp
        center = _finite_vector(obstacle.center, 3, 'obstacle centre')
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (
            float(c) for c in center)
        marker.pose.orientation.w = 1.0
        diameter = 2.0 * float(obstacle.radius)
        marker.scale.x = marker.scale.y = marker.scale.z = diameter
        body = getattr(obstacle, 'body_radius', None)
        if body is not None:
            marker.text = f'{BODY_RADIUS_KEY}={float(body)!r}'
        marker.color.r, marker.color.g, marker.color.b, marker.color.a = (float(c) for c in rgba)
        array.markers.append(marker)
    return array


# --------------------------------------------------------------------------------------------
# JSON status messages
# --------------------------------------------------------------------------------------------

def to_json(data):
    """Return ``data`` as strict JSON text (numpy values converted, NaN/inf as null)."""
    return json.dumps(to_plain(data, strict=True), allow_nan=False, sort_keys=True)


def json_msg(data):
    """Return a std_msgs/String holding ``data`` as JSON."""
    return String(data=to_json(data))


def status_msg(status, **fields):
    """Return a std_msgs/String with the JSON object ``{"status": status, **fields}``."""
    return json_msg({'status': str(status), **fields})


def json_from_msg(msg):
    """Return the JSON object of a std_msgs/String; raise ValueError if it is not one."""
    try:
        data = json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise ValueError(f'not valid JSON: {exc}') from None
    except RecursionError:  # e.g. '[' * 100000: the decoder recurses once per level
        raise ValueError('JSON nested too deeply to decode') from None
    if not isinstance(data, dict):
        raise ValueError(f'expected a JSON object, got {type(data).__name__}')
    return data
