"""Exact forward kinematics and positional Jacobian of a serial arm parsed from its URDF.

The chain is read once with yourdfpy; evaluation is our own vectorised numpy code, so a whole
trajectory (T x 7 configurations) is one call inside the optimiser's inner loop.
"""

from pathlib import Path

import numpy as np

from coadapt_ros.resources import share_path

BAXTER_LEFT_JOINTS = ('left_s0', 'left_s1', 'left_e0', 'left_e1',
                      'left_w0', 'left_w1', 'left_w2')


def _rotation_about_each(axes, angles):
    """Rotation matrices about unit ``axes`` (n, 3) by ``angles`` (..., n) -> (..., n, 3, 3)."""
    x, y, z = axes[:, 0], axes[:, 1], axes[:, 2]
    c, s = np.cos(angles), np.sin(angles)
    v = 1.0 - c
    rot = np.empty(np.shape(angles) + (3, 3))
    rot[..., 0, 0] = c + x * x * v
    rot[..., 0, 1] = x * y * v - z * s
    rot[..., 0, 2] = x * z * v + y * s
    rot[..., 1, 0] = y * x * v + z * s
    rot[..., 1, 1] = c + y * y * v
    rot[..., 1, 2] = y * z * v - x * s
    rot[..., 2, 0] = z * x * v - y * s
    rot[..., 2, 1] = z * y * v + x * s
    rot[..., 2, 2] = c + z * z * v
    return rot


class ArmKinematics:
    """Forward kinematics of a serial chain of revolute joints.

    Parameters
    ----------
    joint_origins : array_like, shape (n, 4, 4)
        Transform from each joint's parent link frame to the joint frame (at zero angle).
    joint_axes : array_like, shape (n, 3)
        Rotation axis of each joint in its own frame (unit vectors).
    base_to_first : array_like, shape (4, 4)
        Fixed transform from the base frame to the first joint's parent link.
    last_to_tool : array_like, shape (4, 4)
        Fixed transform from the last joint's child link to the tool frame.
    joint_names, lower, upper, velocity_limits : sequences of length n
        Names and limits (rad, rad/s) of the joints, in chain order.
    """

    def __init__(self, joint_origins, joint_axes, base_to_first, last_to_tool,
                 joint_names, lower, upper, velocity_limits):
        self._origins = np.array(joint_origins, dtype=float)
        axes = np.array(joint_axes, dtype=float)
        self._axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        self._base = np.array(base_to_first, dtype=float)
        self._tool = np.array(last_to_tool, dtype=float)
        self.joint_names = tuple(joint_names)
        self.lower = np.array(lower, dtype=float)
        self.upper = np.array(upper, dtype=float)
        self.velocity_limits = np.array(velocity_limits, dtype=float)
        self.n_joints = len(self.joint_names)
        # All-z axes (Baxter) allow a cheaper local transform; the general path stays correct.
        self._z_axes = bool(np.allclose(self._axes, [0.0, 0.0, 1.0]))
        # origin @ Rz(q): columns (0, 1) become cos(q) [o0, o1] + sin(q) [o1, -o0]
        self._cols01 = self._origins[:, :, :2].copy()
        self._cols01_turned = np.stack([self._origins[:, :, 1], -self._origins[:, :, 0]], -1)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(cls, urdf_path, base_link, tool_link, tool_offset=(0.0, 0.0, 0.0)):
        """Build the chain from ``base_link`` to ``tool_link`` of a URDF file.

        The tool point is the ``tool_link`` frame shifted by ``tool_offset`` (m) in that frame.
        """
        import yourdfpy  # parsed once; kept out of module import for fast `import` of the core

        path = Path(urdf_path)
        if not path.is_file():
            raise ValueError(f'URDF file not found: {path}')
        robot = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False)
        by_child = {j.child: j for j in robot.robot.joints}
        chain = []
        link = tool_link
        while link != base_link:
            if link not in by_child:
                raise ValueError(f'no kinematic chain from {base_link!r} to {tool_link!r}')
            joint = by_child[link]
            chain.append(joint)
            link = joint.parent
        chain.reverse()

        fixed = np.eye(4)
        base_to_first = None
        origins, axes, names, lower, upper, vel = [], [], [], [], [], []
        for joint in chain:
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)
            if joint.type == 'fixed':
                fixed = fixed @ origin
                continue
            if joint.type not in ('revolute', 'continuous'):
                raise ValueError(f'joint {joint.name!r}: unsupported type {joint.type!r}')
            if base_to_first is None:
                base_to_first, origin = fixed, origin
            else:
                origin = fixed @ origin
            fixed = np.eye(4)
            origins.append(origin)
            axes.append(np.asarray(joint.axis if joint.axis is not None else [1, 0, 0], float))
            names.append(joint.name)
            limit = joint.limit
            continuous = joint.type == 'continuous' or limit is None
            lower.append(-np.inf if continuous else float(limit.lower))
            upper.append(np.inf if continuous else float(limit.upper))
            vel.append(np.inf if limit is None or limit.velocity is None
                       else float(limit.velocity))
        if base_to_first is None:
            raise ValueError(f'no movable joint between {base_link!r} and {tool_link!r}')
        offset = np.asarray(tool_offset, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f'tool_offset must be 3 finite numbers, got {tool_offset!r}')
        tool = fixed.copy()
        tool[:3, 3] = fixed[:3, 3] + fixed[:3, :3] @ offset
        return cls(origins, axes, base_to_first, tool, names, lower, upper, vel)

    @classmethod
    def baxter_left(cls, tool_offset=(0.0, 0.0, 0.0), urdf_path=None):
        """Baxter's left arm from ``urdf/baxter_left_arm.urdf``, tool at left_gripper."""
        path = urdf_path or share_path('urdf', 'baxter_left_arm.urdf')
        kin = cls.from_urdf(path, 'base', 'left_gripper', tool_offset)
        if kin.joint_names != BAXTER_LEFT_JOINTS:
            raise ValueError(f'unexpected joints in {path}: {kin.joint_names}')
        return kin

    # ------------------------------------------------------------------ evaluation
    def _check(self, q):
        q = np.asarray(q, dtype=float)
        if q.ndim == 0 or q.shape[-1] != self.n_joints:
            raise ValueError(f'joint configuration must have last dimension {self.n_joints}, '
                             f'got shape {q.shape}')
        if not np.isfinite(q).all():
            raise ValueError('joint configuration contains NaN or inf')
        return q

    def _local_transforms(self, q):
        """Return each joint's transform from its parent link at angle q: (..., n, 4, 4)."""
        origins = self._origins
        if not self._z_axes:
            local = np.broadcast_to(origins, q.shape + (4, 4)).copy()
            local[..., :3, :3] = origins[:, :3, :3] @ _rotation_about_each(self._axes, q)
            return local
        # origin @ Rz(q) only mixes the first two columns of the origin: no 4x4 products
        local = np.empty(q.shape + (4, 4))
        local[..., :2] = (self._cols01 * np.cos(q)[..., None, None]
                          + self._cols01_turned * np.sin(q)[..., None, None])
        local[..., 2:] = origins[:, :, 2:]
        return local

    def _frames(self, q):
        """Joint frames and the tool frame for configurations ``q`` (..., n).

        Returns
        -------
        rot : ndarray, shape (..., n + 1, 3, 3)
            Orientation of each joint frame (after its rotation) and, last, of the tool frame.
        pos : ndarray, shape (..., n + 1, 3)
            Origin of each joint frame and, last, of the tool point, in the base frame.
        """
        local = self._local_transforms(q)
        frames = np.empty(q.shape[:-1] + (self.n_joints + 1, 4, 4))
        current = self._base
        for i in range(self.n_joints):  # a chain is sequential; each step is one batch matmul
            current = frames[..., i, :, :] = current @ local[..., i, :, :]
        frames[..., -1, :, :] = current @ self._tool
        return frames[..., :3, :3], frames[..., :3, 3]

    def pose(self, q):
        """Tool frame in the base frame.

        Parameters
        ----------
        q : array_like, shape (..., n)

        Returns
        -------
        ndarray, shape (..., 4, 4)
        """
        q = self._check(q)
        rot, pos = self._frames(q)
        out = np.zeros(q.shape[:-1] + (4, 4))
        out[..., :3, :3] = rot[..., -1, :, :]
        out[..., :3, 3] = pos[..., -1, :]
        out[..., 3, 3] = 1.0
        return out

    def fk(self, q):
        """Tool point in the base frame: (..., n) -> (..., 3)."""
        q = self._check(q)
        return self._frames(q)[1][..., -1, :].copy()

    def jacobian(self, q):
        """Positional Jacobian d fk / d q: (..., n) -> (..., 3, n)."""
        q = self._check(q)
        return self.fk_and_jacobian(q)[1]

    def fk_and_jacobian(self, q):
        """Tool point (..., 3) and positional Jacobian (..., 3, n) from one pass of the chain."""
        q = self._check(q)
        rot, pos = self._frames(q)
        axes = self._world_axes(rot)
        lever = pos[..., -1:, :] - pos[..., :-1, :]
        jac = np.empty(q.shape[:-1] + (3, self.n_joints))  # column j = axis_j x lever_j
        jac[..., 0, :] = axes[..., 1] * lever[..., 2] - axes[..., 2] * lever[..., 1]
        jac[..., 1, :] = axes[..., 2] * lever[..., 0] - axes[..., 0] * lever[..., 2]
        jac[..., 2, :] = axes[..., 0] * lever[..., 1] - axes[..., 1] * lever[..., 0]
        return pos[..., -1, :].copy(), jac

    def _world_axes(self, rot):
        """Return the joint axes in the base frame, (..., n, 3), from ``_frames``' rotations."""
        if self._z_axes:
            return rot[..., :-1, :, 2]
        return np.einsum('...jab,jb->...ja', rot[..., :-1, :, :], self._axes)

    def inverse(self, target, q_init, tool_axis=None, axis_weight=0.3, q_rest=None,
                rest_gain=0.05, tol=1e-5, max_iter=200):
        """Solve position inverse kinematics by damped least squares inside the limits.

        Parameters
        ----------
        target : array_like, shape (3,)
            Desired tool point in the base frame (m).
        q_init : array_like, shape (n,)
            Initial guess (not modified).
        tool_axis : array_like, shape (3,), optional
            If given, the tool frame's z axis is also pulled towards this base-frame direction
            (e.g. ``(0, 0, -1)`` for a gripper pointing down), weighted by ``axis_weight``.
        q_rest : array_like, shape (n,), optional
            Posture the null space is pulled towards with ``rest_gain``; default ``q_init``.
        tol : float
            Position tolerance (m).
        max_iter : int
            Iteration limit.

        Returns
        -------
        q : ndarray, shape (n,)
            Solution, always inside the joint limits.
        converged : bool
            Whether the position error fell below ``tol``. If the position cannot be reached
            with the requested ``tool_axis``, the position wins and the axis is approximate.
        """
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f'IK target must be 3 finite numbers, got {target!r}')
        q = self.clip(np.array(q_init, dtype=float).reshape(self.n_joints))
        rest = q.copy() if q_rest is None else self.clip(np.asarray(q_rest, dtype=float))
        axis = None if tool_axis is None else np.asarray(tool_axis, float)
        if axis is not None:
            axis = axis / np.linalg.norm(axis)
        damping = 1e-3
        for _ in range(max_iter):
            rot, pos = self._frames(q)
            err = target - pos[-1]
            if np.linalg.norm(err) < tol and (axis is None or axis_weight == 0.0 or
                                              np.dot(rot[-1][:, 2], axis) > 0.999):
                return q, True
            axes_world = self._world_axes(rot)
            jac = np.cross(axes_world, pos[-1] - pos[:-1]).T
            jmat, evec = jac, err
            if axis is not None and axis_weight > 0.0:
                # d z_tool / d q_j = a_j x z_tool; move z_tool towards axis on the sphere
                z_tool = rot[-1][:, 2]
                jmat = np.vstack([jac, axis_weight * np.cross(axes_world, z_tool).T])
                evec = np.concatenate(
                    [err, axis_weight * (axis - np.dot(z_tool, axis) * z_tool)])
            jjt = jmat @ jmat.T + damping * np.eye(jmat.shape[0])
            pinv = jmat.T @ np.linalg.solve(jjt, np.eye(jmat.shape[0]))
            null = np.eye(self.n_joints) - pinv @ jmat
            # the posture pull is switched off near the target so it cannot stall convergence
            gain = rest_gain if np.linalg.norm(err) > 1e-3 else 0.0
            step = pinv @ evec + null @ (gain * (rest - q))
            norm = np.linalg.norm(step)
            if norm > 0.3:
                step *= 0.3 / norm
            q = self.clip(q + step)
        if axis is not None and axis_weight > 0.0:
            # orientation is the soft part: out of reach with it, reach the position exactly
            return self.inverse(target, q, None, 0.0, rest, 0.0, tol, max_iter)
        _, pos = self._frames(q)
        return q, bool(np.linalg.norm(target - pos[-1]) < tol)

    def within_limits(self, q, tol=0.0):
        """Whether every configuration in ``q`` (..., n) lies inside the position limits."""
        q = self._check(q)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)

    def clip(self, q):
        """Clip configurations into the joint limits (returns a new array)."""
        return np.clip(self._check(q), self.lower, self.upper)
