"""PyBullet stand-in for Baxter's left arm: position control, contacts, TinyRenderer snapshots.

No rclpy here: :class:`ArmSimulator` is driven by ``sim_node`` (and usable from scripts).

Each obstacle has two spheres around its centre ``O_k``: its body (``body_radius``), the
object itself, and the paper's safety zone ``d_k``, the smallest distance the TOOL POINT (the
``tool_link`` frame shifted by ``tool_offset``, the point of ``ArmKinematics.fk``) must keep
from ``O_k``. The body is a PyBullet collision shape used for distance queries (it never pushes
the arm); the zone is drawn translucent around it. :meth:`ArmSimulator.contacts` reports

- the tool point closer than ``d_k - zone_tolerance`` to a centre (link ``'tool_point'``): a
  collision, the planner promised it would not happen;
- any link touching an object's body: a collision (``body_links_collide``, default);
- any link's geometry inside a safety zone: a zone intrusion, a collision only with
  ``zone_links_collide`` (the forearm may pass through a zone the tool point keeps out of);
- any link touching the table, which is solid (the arm is stopped by it): a collision.
"""

import struct
import zlib

from coadapt_ros.util.fileio import atomic_write_bytes
import numpy as np
import pybullet
from scipy.interpolate import CubicHermiteSpline

#: Link name of the tool-point entries of :meth:`ArmSimulator.contacts`.
TOOL_POINT = 'tool_point'
#: Colour of obstacle spheres (translucent red) and of the executed tool trail.
OBSTACLE_RGBA = (0.85, 0.15, 0.1, 0.45)
#: Colour of the obstacles' bodies (inside their safety zones).
BODY_RGBA = (0.95, 0.55, 0.1, 0.9)
TRAIL_RGBA = (0.1, 0.3, 0.9, 1.0)


def write_png(path, rgb):
    """Write an (H, W, 3) or (H, W, 4) uint8 image as a PNG file (no imaging library needed).

    Atomically (:func:`coadapt_ros.util.fileio.atomic_write_bytes`): a failed write (a full disk)
    leaves no partial PNG behind.

    Parameters
    ----------
    path : str or pathlib.Path
    rgb : ndarray, shape (H, W, 3) or (H, W, 4), dtype uint8
    """
    image = np.ascontiguousarray(rgb, dtype=np.uint8)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f'image must have shape (H, W, 3|4), got {image.shape}')
    height, width, channels = image.shape
    rows = np.hstack([np.zeros((height, 1), dtype=np.uint8), image.reshape(height, -1)])
    color_type = 2 if channels == 3 else 6

    def chunk(kind, data):
        body = kind + data
        return struct.pack('>I', len(data)) + body + struct.pack('>I', zlib.crc32(body))

    header = struct.pack('>IIBBBBB', width, height, 8, color_type, 0, 0, 0)
    png = (b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', header)
           + chunk(b'IDAT', zlib.compress(rows.tobytes(), 6)) + chunk(b'IEND', b''))
    atomic_write_bytes(path, png)


class TrajectoryPlan:
    """Joint targets over time from trajectory points: cubic Hermite or piecewise linear.

    Parameters
    ----------
    times : ndarray, shape (T,)
        Strictly increasing, seconds from the start of execution.
    positions : ndarray, shape (T, J)
    velocities : ndarray, shape (T, J), optional
        When given, the targets follow a cubic Hermite spline through positions and
        velocities; otherwise positions are interpolated linearly.
    """

    def __init__(self, times, positions, velocities=None):
        self.times = np.array(times, dtype=float)
        self.positions = np.array(positions, dtype=float)
        self.duration = float(self.times[-1])
        self._spline = None
        if velocities is not None and len(self.times) > 1:
            self._spline = CubicHermiteSpline(self.times, self.positions, velocities, axis=0)

    def sample(self, t):
        """Return target positions and velocities (J,) at time ``t`` (held after the end)."""
        if len(self.times) == 1 or t >= self.duration:
            return self.positions[-1].copy(), np.zeros(self.positions.shape[1])
        t = max(t, self.times[0])
        if self._spline is not None:
            return self._spline(t), self._spline(t, 1)
        index = int(np.clip(np.searchsorted(self.times, t, side='right') - 1, 0,
                            len(self.times) - 2))
        t0, t1 = self.times[index], self.times[index + 1]
        slope = (self.positions[index + 1] - self.positions[index]) / (t1 - t0)
        return self.positions[index] + slope * (t - t0), slope

    def positions_at(self, times):
        """Return the target positions (N, J) at ``times`` (N,), held after the end.

        The positions of :meth:`sample`, for many times in one call.
        """
        times = np.clip(np.asarray(times, dtype=float), self.times[0], self.duration)
        if len(self.times) == 1:
            return np.repeat(self.positions[-1:], len(times), axis=0)
        if self._spline is not None:
            return self._spline(times)
        index = np.clip(np.searchsorted(self.times, times, side='right') - 1, 0,
                        len(self.times) - 2)
        t0, t1 = self.times[index], self.times[index + 1]
        within = ((times - t0) / (t1 - t0))[:, None]
        return self.positions[index] + within * (self.positions[index + 1]
                                                 - self.positions[index])

    def extremes(self):
        """Return each segment's lowest and highest positions and its fastest joint speeds.

        Exact, between the points too: a cubic through given point velocities can overshoot
        its points and move faster than any point velocity or than the segment's mean (up
        to 1.5 times the mean between two points at rest), so checking the points alone
        does not check what the arm follows.

        Returns
        -------
        low, high : ndarray, shape (S, J)
            The smallest and largest position of each joint over each of the S = T - 1
            segments (T = 1: the one point, S = 1).
        speed : ndarray, shape (S, J)
            The largest absolute velocity (rad/s) of each joint over each segment.
        """
        if len(self.times) == 1:
            return self.positions.copy(), self.positions.copy(), np.zeros_like(self.positions)
        if self._spline is None:
            first, second = self.positions[:-1], self.positions[1:]
            speed = np.abs(second - first) / np.diff(self.times)[:, None]
            return np.minimum(first, second), np.maximum(first, second), speed
        c3, c2, c1, c0 = self._spline.c  # p(x) = c3 x^3 + c2 x^2 + c1 x + c0, x from t_i
        length = np.broadcast_to(np.diff(self.times)[:, None], c0.shape)
        with np.errstate(divide='ignore', invalid='ignore'):
            root = np.sqrt(c2 ** 2 - 3.0 * c3 * c1)  # NaN: no real root
            candidates = np.stack([
                np.zeros_like(c0), length,
                -c2 / (3.0 * c3),                       # the velocity's extremum
                (-c2 + root) / (3.0 * c3), (-c2 - root) / (3.0 * c3),  # zero velocity
                -c1 / (2.0 * c2)])                      # zero velocity when c3 = 0
        inside = np.isfinite(candidates) & (candidates >= 0.0) & (candidates <= length)
        x = np.where(inside, candidates, 0.0)
        positions = ((c3 * x + c2) * x + c1) * x + c0
        velocities = (3.0 * c3 * x + 2.0 * c2) * x + c1
        return positions.min(axis=0), positions.max(axis=0), np.abs(velocities).max(axis=0)

    def command(self, t, step):
        """Return the motor command (J,), (J,) of the physics step from ``t`` to ``t + step``.

        PyBullet's position motor asks, for the coming step of length ``h``, the joint velocity
        ``kp (q* - q) / h + kd (v* - v) + v`` (``kd = 1``: ``kp (q* - q) / h + v*``), so the
        plan's position at the START of the step with the step's mean velocity lands the arm
        on the plan at the step's end, corners included (the target at the step's end with
        its slope led the plan by one step, ``v h``).

        Parameters
        ----------
        t : float
            Start of the physics step (s from the start of execution).
        step : float
            Its length (s), > 0.

        Returns
        -------
        target : ndarray, shape (J,)
            The plan's positions at ``t``.
        velocity : ndarray, shape (J,)
            ``(plan(t + step) - plan(t)) / step``.
        """
        if not step > 0.0:
            raise ValueError(f'step must be > 0 s, got {step}')
        start, end = self.positions_at([t, t + step])
        return start, (end - start) / step


class ArmSimulator:
    """The arm and the table in a PyBullet world, stepped by the caller.

    Parameters
    ----------
    arm_urdf, table_urdf : str
        URDF files (the arm with joints named like Baxter's, the table in the base frame).
    joint_names : sequence of str
        Revolute joints to control, in order.
    gui : bool
        Open a PyBullet window instead of the headless DIRECT mode.
    time_step : float
        Physics step (s).
    position_gain, velocity_gain : float
        PyBullet position-control gains.
    force_scale : float
        Motor force limit as a multiple of the URDF effort limits.
    tool_link : str or None
        Link whose frame carries the tool point; None: the last link.
    tool_offset : array_like, shape (3,)
        Tool point in the ``tool_link`` frame (m), as ``ArmKinematics.baxter_left``'s.
    """

    def __init__(self, arm_urdf, table_urdf, joint_names, *, gui=False, time_step=1.0 / 400,
                 position_gain=0.3, velocity_gain=1.0, force_scale=1.0,
                 tool_link='left_gripper', tool_offset=(0.0, 0.0, 0.0)):
        self.tool_offset = _tool_offset(tool_offset)
        self.client = pybullet.connect(pybullet.GUI if gui else pybullet.DIRECT)
        if self.client < 0:
            raise OSError('cannot connect to PyBullet (GUI needs a display)')
        self._p = _Bound(self.client)
        self._p.setGravity(0.0, 0.0, -9.81)
        self._p.setTimeStep(time_step)
        self.time_step = time_step
        try:  # a file PyBullet cannot load is a bad parameter (one line), not a traceback
            self.arm = self._p.loadURDF(str(arm_urdf), useFixedBase=True,
                                        flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
            self.table = self._p.loadURDF(str(table_urdf), useFixedBase=True)
            self._read_joints(list(joint_names), tool_link)
        except (pybullet.error, ValueError) as error:
            pybullet.disconnect(self.client)
            raise ValueError(f'cannot load the arm {arm_urdf} and table {table_urdf} URDFs: '
                             f'{error}') from None
        self.forces = self.effort_limits * force_scale
        self.position_gain = position_gain
        self.velocity_gain = velocity_gain
        self._obstacles = {}
        self._obstacle_bodies = {}
        self._zone_bodies = {}
        self._trail_bodies = []
        self.reset_joints(np.zeros(len(self.joint_names)))

    def _read_joints(self, joint_names, tool_link):
        """Find the controlled joints, all links and the tool link; read the URDF limits."""
        by_name, self.link_names = {}, {-1: 'base'}
        for index in range(self._p.getNumJoints(self.arm)):
            info = self._p.getJointInfo(self.arm, index)
            by_name[info[1].decode()] = info
            self.link_names[index] = info[12].decode()
        missing = [name for name in joint_names if name not in by_name]
        if missing:
            raise ValueError(f'the arm URDF lacks joints {missing}')
        infos = [by_name[name] for name in joint_names]
        self.joint_names = joint_names
        self.joint_indices = [info[0] for info in infos]
        self.lower = np.array([info[8] for info in infos])
        self.upper = np.array([info[9] for info in infos])
        self.effort_limits = np.array([info[10] for info in infos])
        self.velocity_limits = np.array([info[11] for info in infos])
        if tool_link is None:
            self.tool_link = max(self.link_names)  # the last link
        else:
            by_link = {name: index for index, name in self.link_names.items()}
            if tool_link not in by_link:
                raise ValueError(f'the arm URDF lacks the tool link {tool_link!r}')
            self.tool_link = by_link[tool_link]

    # ---------------------------------------------------------------- state and control

    def positions(self):
        """Return the joint positions (J,)."""
        states = self._p.getJointStates(self.arm, self.joint_indices)
        return np.array([state[0] for state in states])

    def velocities(self):
        """Return the joint velocities (J,)."""
        states = self._p.getJointStates(self.arm, self.joint_indices)
        return np.array([state[1] for state in states])

    def efforts(self):
        """Return the applied motor torques (J,)."""
        states = self._p.getJointStates(self.arm, self.joint_indices)
        return np.array([state[3] for state in states])

    def joint_state(self):
        """Return the joint positions, velocities and applied motor torques, (J,) each."""
        states = np.array([(state[0], state[1], state[3]) for state in
                           self._p.getJointStates(self.arm, self.joint_indices)])
        return states[:, 0], states[:, 1], states[:, 2]

    def reset_joints(self, positions):
        """Put the arm at ``positions`` (J,) at rest and hold it there."""
        positions = np.asarray(positions, dtype=float)
        for index, value in zip(self.joint_indices, positions):
            self._p.resetJointState(self.arm, index, float(value), 0.0)
        self.command(positions, np.zeros_like(positions))

    def command(self, positions, velocities):
        """Set position-control targets (J,) and target velocities (J,)."""
        count = len(self.joint_indices)
        self._p.setJointMotorControlArray(
            self.arm, self.joint_indices, pybullet.POSITION_CONTROL,
            targetPositions=[float(v) for v in positions],
            targetVelocities=[float(v) for v in velocities],
            forces=self.forces.tolist(), positionGains=[self.position_gain] * count,
            velocityGains=[self.velocity_gain] * count)

    def step(self, count=1):
        """Advance the physics ``count`` steps; return the tool clearances' minima over them.

        Returns
        -------
        dict
            Per obstacle key, the smallest :meth:`tool_clearances` value after any of the
            steps (m); empty without obstacles. A fast tool cannot cross a zone unseen between
            two control periods.
        """
        minima = {}
        for _ in range(count):
            self._p.stepSimulation()
            if self._obstacles:
                for key, value in self.tool_clearances().items():
                    minima[key] = min(value, minima.get(key, np.inf))
        return minima

    def tool_position(self):
        """Return the tool point (3,) in the base frame: ``tool_link`` + ``tool_offset``."""
        state = self._p.getLinkState(self.arm, self.tool_link, computeForwardKinematics=True)
        rotation = np.array(self._p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        return np.array(state[4]) + rotation @ self.tool_offset

    def link_positions(self):
        """Return each link's frame origin (3,) in the base frame, keyed by link name."""
        return {name: np.array(self._p.getLinkState(self.arm, index,
                                                    computeForwardKinematics=True)[4])
                for index, name in self.link_names.items() if index >= 0}

    # ---------------------------------------------------------------- obstacles and contacts

    def set_obstacles(self, obstacles):
        """Replace the obstacle spheres; ``obstacles`` maps a key to an Obstacle."""
        for body in list(self._obstacle_bodies.values()) + list(self._zone_bodies.values()):
            self._p.removeBody(body)
        self._obstacles = dict(obstacles)
        self._obstacle_bodies = {key: self._add_sphere(obstacle)
                                 for key, obstacle in self._obstacles.items()}
        self._zone_bodies = {key: self._p.createMultiBody(
            0.0, -1, self._p.createVisualShape(pybullet.GEOM_SPHERE,
                                               radius=float(obstacle.radius),
                                               rgbaColor=OBSTACLE_RGBA),
            basePosition=[float(c) for c in obstacle.center])
            for key, obstacle in self._obstacles.items()}

    def _add_sphere(self, obstacle):
        """Create the object's body sphere: it reports distances but never pushes the arm."""
        radius = float(_body_radius(obstacle))
        shape = self._p.createCollisionShape(pybullet.GEOM_SPHERE, radius=radius)
        visual = self._p.createVisualShape(pybullet.GEOM_SPHERE, radius=radius,
                                           rgbaColor=BODY_RGBA)
        body = self._p.createMultiBody(0.0, shape, visual,
                                       basePosition=[float(c) for c in obstacle.center])
        for link in self.link_names:
            self._p.setCollisionFilterPair(self.arm, body, link, -1, 0)
        self._p.setCollisionFilterPair(self.table, body, -1, -1, 0)
        return body

    def contacts(self, margin=0.0, table_margin=0.002, zone_tolerance=0.001,
                 zone_links_collide=False, tool_clearances=None, body_links_collide=True):
        """Return the arm's current contacts with the objects, their safety zones and the table.

        Parameters
        ----------
        margin : float
            Report links closer than this (m) to a safety zone's or a body's surface; 0:
            touching or inside.
        table_margin : float
            The same for the solid table, where the solver keeps a resting link about a
            millimetre off the surface.
        zone_tolerance : float
            Report the tool point only when closer than ``d_k - zone_tolerance`` (m) to a
            centre: the planner's guarantee is ``>= d_k`` up to numerical noise.
        zone_links_collide : bool
            Count links inside a safety zone as collisions (the strict rule) rather than as
            mere zone intrusions.
        tool_clearances : dict, optional
            Tool clearances per obstacle key to judge the tool point by, e.g. the minima
            :meth:`step` returned (the current state included); keys it lacks are judged by
            the current :meth:`tool_clearances`.
        body_links_collide : bool
            Count a link touching an object's body as a collision (the default: a real arm
            collides with every link it has).

        Returns
        -------
        list of dict
            ``{'object': 'table' | 'obstacle', 'key': (ns, id) or None, 'kind': str,
            'link': str, 'distance': float, 'zone_intrusion': bool, 'body_contact': bool,
            'body_distance': float or None, 'collision': bool}`` with the smallest distance
            per (object, key, link). For an obstacle ``distance`` is to its safety zone's
            surface, ``body_distance`` to its body's; ``link`` is :data:`TOOL_POINT` for the
            tool point, whose ``distance`` is its distance to the centre minus ``d_k``.
        """
        found = {}
        for point in self._p.getClosestPoints(self.arm, self.table, table_margin):
            distance = point[8]
            if distance > table_margin:
                continue
            link = self.link_names.get(point[3], str(point[3]))
            pair = ('table', None, link)
            if pair not in found or distance < found[pair]['distance']:
                found[pair] = {'object': 'table', 'key': None, 'kind': 'table', 'link': link,
                               'distance': float(distance), 'zone_intrusion': False,
                               'body_contact': False, 'body_distance': None,
                               'collision': True}
        for key, body in self._obstacle_bodies.items():
            obstacle = self._obstacles[key]
            zone = float(obstacle.radius) - float(_body_radius(obstacle))   # zone - body
            # the zone and the body are concentric spheres: one query measures both
            for point in self._p.getClosestPoints(self.arm, body, zone + margin):
                body_distance = float(point[8])
                distance = body_distance - zone
                in_zone, touching = distance <= margin, body_distance <= margin
                if not (in_zone or touching):
                    continue
                link = self.link_names.get(point[3], str(point[3]))
                pair = ('obstacle', key, link)
                if pair not in found or distance < found[pair]['distance']:
                    found[pair] = {'object': 'obstacle', 'key': key, 'kind': obstacle.kind,
                                   'link': link, 'distance': distance,
                                   'zone_intrusion': in_zone, 'body_contact': touching,
                                   'body_distance': body_distance,
                                   'collision': bool((touching and body_links_collide)
                                                     or (in_zone and zone_links_collide))}
        given = tool_clearances or {}
        current = {} if set(self._obstacles) <= set(given) else self.tool_clearances()
        for key in self._obstacles:
            clearance = min(given.get(key, np.inf), current.get(key, np.inf))
            if clearance < -zone_tolerance:
                found[('obstacle', key, TOOL_POINT)] = {
                    'object': 'obstacle', 'key': key, 'kind': self._obstacles[key].kind,
                    'link': TOOL_POINT, 'distance': clearance, 'zone_intrusion': True,
                    'body_contact': False, 'body_distance': None, 'collision': True}
        return list(found.values())

    def tool_clearances(self):
        """Return, per obstacle key, the tool point's distance to the sphere surface (m)."""
        tool = self.tool_position()
        return {key: float(np.linalg.norm(tool - obstacle.center) - obstacle.radius)
                for key, obstacle in self._obstacles.items()}

    # ---------------------------------------------------------------- trail and rendering

    def show_trail(self, points, radius=0.008):
        """Replace the tool trail by small visual-only spheres at ``points`` (N, 3)."""
        self.clear_trail()
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(points) == 0:
            return
        visual = self._p.createVisualShape(pybullet.GEOM_SPHERE, radius=radius,
                                           rgbaColor=TRAIL_RGBA)
        for point in points:  # one body each: batchPositions is not rendered by TinyRenderer
            self._trail_bodies.append(self._p.createMultiBody(
                0.0, -1, visual, basePosition=point.tolist()))

    def clear_trail(self):
        """Remove the tool trail."""
        for body in self._trail_bodies:
            self._p.removeBody(body)
        self._trail_bodies = []

    def render(self, width=640, height=480, target=(0.6, 0.3, -0.1), distance=2.0, yaw=50.0,
               pitch=-30.0, fov=60.0):
        """Render the scene with the TinyRenderer (works headless); return (H, W, 3) uint8."""
        view = self._p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch,
                                                         0.0, 2)
        projection = self._p.computeProjectionMatrixFOV(fov, width / height, 0.05, 20.0)
        _, _, rgba, _, _ = self._p.getCameraImage(width, height, view, projection,
                                                  renderer=pybullet.ER_TINY_RENDERER)
        image = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        return image[:, :, :3].copy()

    def close(self):
        """Disconnect from PyBullet (safe to call twice)."""
        if self.client is not None and self._p.isConnected():
            self._p.disconnect()
        self.client = None


class _Bound:
    """Call pybullet functions with ``physicsClientId`` bound (several worlds per process)."""

    def __init__(self, client):
        self._client = client

    def __getattr__(self, name):
        """Return ``pybullet.<name>`` with this client's id filled in."""
        function = getattr(pybullet, name)

        def bound(*args, **kwargs):
            return function(*args, physicsClientId=self._client, **kwargs)
        return bound


def merge_contacts(worst, contacts):
    """Fold contacts into the worst seen per (object, key, link): smallest distances, any flag.

    Parameters
    ----------
    worst : dict
        ``(object, key, link)`` -> contact (as :meth:`ArmSimulator.contacts` gives); updated
        in place and returned.
    contacts : list of dict
        New contacts, e.g. of one more physics step.

    Returns
    -------
    dict
        ``worst``.
    """
    for contact in contacts:
        pair = (contact['object'], contact['key'], contact['link'])
        kept = worst.get(pair)
        if kept is None:
            worst[pair] = dict(contact)
            continue
        kept['distance'] = min(kept['distance'], contact['distance'])
        if contact.get('body_distance') is not None:
            kept['body_distance'] = min(contact['body_distance'], np.inf if kept.get(
                'body_distance') is None else kept['body_distance'])
        for flag in ('collision', 'zone_intrusion', 'body_contact'):
            kept[flag] = bool(kept.get(flag) or contact.get(flag))
    return worst


def _body_radius(obstacle):
    """Return an obstacle's body radius (m); objects without one are all body (``d_k``)."""
    body = getattr(obstacle, 'body_radius', None)
    return float(obstacle.radius) if body is None else float(body)


def _tool_offset(offset):
    """Return ``offset`` as a finite array (3,), or raise ValueError."""
    try:
        array = np.array(offset, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        array = np.array([])
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f'tool_offset must be 3 finite numbers, got {offset!r}')
    return array
