"""Exact forward kinematics and positional Jacobian of a serial arm parsed from its URDF.

The chain is read once with yourdfpy; evaluation is our own vectorised numpy code, so a whole
trajectory (T x 7 configurations) is one call inside the optimiser's inner loop.

Collision spheres. Every moving link of the chain (from the first joint's child to the tool
link, and the links fixed to them) is covered by spheres built from its URDF ``<collision>``
primitives (:func:`cover_primitive`): a cylinder at least as long as its radius by spheres on
its axis, spaced at most one radius apart (each sphere's radius ``sqrt(R^2 + (s/2)^2)`` <=
1.12 R); a flat cylinder (a disc, e.g. Baxter's hand) by a ring of spheres on its rim and one
at its centre; a box by a grid of spheres each circumscribing one cell. The union of a link's
spheres contains its collision geometry, so keeping every sphere at least ``r_s + body`` from
an object's centre keeps the real link out of the object's body sphere. A ``tool_offset`` (a
tool carried past the tool link) is not covered: the planner keeps its point ``d_k`` from
every object.
"""

from pathlib import Path

import numpy as np

from coadapt_ros.util.resources import share_path
from coadapt_ros.util.validation import finite_float, finite_vector, is_integer_at_least

BAXTER_LEFT_JOINTS = ('left_s0', 'left_s1', 'left_e0', 'left_e1',
                      'left_w0', 'left_w1', 'left_w2')
#: Coordinates of ``a`` and ``b`` whose products give ``a x b``: ``[a1 b2, a2 b0, a0 b1]``
#: minus ``[a2 b1, a0 b2, a1 b0]`` (see :func:`_cross`).
_CROSS_A = np.array([1, 2, 0, 2, 0, 1])
_CROSS_B = np.array([2, 0, 1, 1, 2, 0])


def _cross(a, b):
    """Return the cross products ``a x b`` (..., 3) of vectors (..., 3), ``b`` broadcast.

    Each coordinate is ``a_i b_j - a_j b_i`` as written out coordinate by coordinate, from
    one gather of each operand's coordinates (np.cross costs several times more on small
    arrays).
    """
    terms = a[..., _CROSS_A] * b[..., _CROSS_B]
    return terms[..., :3] - terms[..., 3:]


#: Spheres on the rim of a flat cylinder (a disc), see :func:`cover_primitive`.
DISC_RING = 8


def cover_primitive(kind, size):
    """Return spheres whose union contains a URDF collision primitive (in its own frame).

    Parameters
    ----------
    kind : {'sphere', 'cylinder', 'box'}
    size : tuple of float
        ``(radius,)``, ``(radius, length)`` (axis z, centred) or ``(x, y, z)`` edge lengths (m).

    Returns
    -------
    centres : ndarray, shape (m, 3)
    radii : ndarray, shape (m,)
    """
    if kind == 'sphere':
        return np.zeros((1, 3)), np.array([float(size[0])])
    if kind == 'cylinder':
        radius, length = (float(v) for v in size)
        if length >= radius:   # along the axis, at most one radius apart
            count = int(np.ceil(length / radius - 1e-9))
            spacing = length / count
            z = -0.5 * length + spacing * (np.arange(count) + 0.5)
            centres = np.column_stack([np.zeros(count), np.zeros(count), z])
            return centres, np.full(count, np.hypot(radius, 0.5 * spacing))
        # a disc: a ring of DISC_RING spheres at 0.75 R covering the rim, one at the centre
        # for what the ring leaves uncovered
        half = 0.5 * length
        ring, angle = 0.75 * radius, np.pi / DISC_RING
        ring_radius = np.sqrt(ring * ring + radius * radius - 2.0 * ring * radius * np.cos(angle)
                              + half * half)
        reach = np.sqrt(ring_radius ** 2 - half * half)   # in the disc's mid-plane
        inner = ring * np.cos(angle) - np.sqrt(max(reach ** 2 - (ring * np.sin(angle)) ** 2,
                                                   0.0))
        phi = 2.0 * angle * np.arange(DISC_RING)
        centres = np.column_stack([ring * np.cos(phi), ring * np.sin(phi),
                                   np.zeros(DISC_RING)])
        radii = np.full(DISC_RING, ring_radius)
        if inner > 0.0:
            centres = np.vstack([centres, np.zeros(3)])
            radii = np.append(radii, np.hypot(inner, half))
        return centres, radii
    if kind == 'box':
        dims = np.array([float(v) for v in size])
        cell = 1.2 * dims.min()   # cells about as long as the box is thin
        counts = np.maximum(1, np.ceil(dims / cell - 1e-9)).astype(int)
        edges = dims / counts
        axes = [-0.5 * d + e * (np.arange(c) + 0.5) for d, e, c in zip(dims, edges, counts)]
        centres = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing='ij')], axis=1)
        return centres, np.full(len(centres), 0.5 * float(np.linalg.norm(edges)))
    raise ValueError(f'unsupported collision primitive {kind!r}')


def _link_spheres(link):
    """Return (centres (m, 3), radii (m,)) covering a yourdfpy link's collision elements."""
    centres, radii = [], []
    for collision in link.collisions:
        geometry = collision.geometry
        if geometry.cylinder is not None:
            local = cover_primitive('cylinder', (geometry.cylinder.radius,
                                                 geometry.cylinder.length))
        elif geometry.box is not None:
            local = cover_primitive('box', tuple(geometry.box.size))
        elif geometry.sphere is not None:
            local = cover_primitive('sphere', (geometry.sphere.radius,))
        else:
            raise ValueError(f'link {link.name!r}: only box, cylinder and sphere collision '
                             'geometry is supported (no meshes)')
        origin = np.eye(4) if collision.origin is None else np.asarray(collision.origin, float)
        centres.append(local[0] @ origin[:3, :3].T + origin[:3, 3])
        radii.append(local[1])
    if not centres:
        return np.zeros((0, 3)), np.zeros(0)
    return np.vstack(centres), np.concatenate(radii)


class ChainPass:
    """One evaluation of the chain (see :meth:`ArmKinematics.chain_pass`)."""

    __slots__ = ('tool', 'jac', 'centres', 'axes', 'origins')

    def __init__(self, tool, jac, centres, axes, origins):
        self.tool, self.jac, self.centres = tool, jac, centres
        self.axes, self.origins = axes, origins

    def rows(self, index):
        """Return the pass of the configurations ``index`` (a slice: views) of a batch."""
        return ChainPass(self.tool[index], self.jac[index], self.centres[index],
                         self.axes[index], self.origins[index])

    @staticmethod
    def stacked(first, second):
        """Return one pass of the configurations of ``first``, then those of ``second``."""
        return ChainPass(*(np.concatenate([getattr(first, name), getattr(second, name)])
                           for name in ChainPass.__slots__))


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


def _chain_spheres(robot, placed):
    """Return the ``spheres`` argument of ArmKinematics for the moving links ``placed``.

    ``placed`` maps each moving link of the chain to (joint frame index, transform from that
    frame); links hanging off them by fixed joints (off the chain) are added too.
    """
    placed = dict(placed)
    links = {link.name: link for link in robot.robot.links}
    grew = True
    while grew:   # fixed children of moving links move with them
        grew = False
        for joint in robot.robot.joints:
            if joint.type == 'fixed' and joint.parent in placed and joint.child not in placed:
                frame, transform = placed[joint.parent]
                origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)
                placed[joint.child] = (frame, transform @ origin)
                grew = True
    frames, offsets, radii, names = [], [], [], []
    for name, (frame, transform) in placed.items():
        centres, sizes = _link_spheres(links[name])
        frames += [frame] * len(sizes)
        offsets.append(centres @ transform[:3, :3].T + transform[:3, 3])
        radii.append(sizes)
        names += [name] * len(sizes)
    if not names:
        return None
    return np.array(frames), np.vstack(offsets), np.concatenate(radii), tuple(names)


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
    spheres : tuple, optional
        Collision spheres ``(frames (S,), offsets (S, 3), radii (S,), links (S,))``: sphere s
        moves with joint frame ``frames[s]`` (the child frame of that joint, after its
        rotation) at ``offsets[s]`` in it; ``links`` names the link each covers. Default:
        none (``from_urdf`` builds them from the collision geometry).
    """

    def __init__(self, joint_origins, joint_axes, base_to_first, last_to_tool,
                 joint_names, lower, upper, velocity_limits, spheres=None):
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
        if spheres is None:
            spheres = (np.zeros(0, int), np.zeros((0, 3)), np.zeros(0), ())
        frames, offsets, radii, links = spheres
        self._sphere_frame = np.array(frames, dtype=int).reshape(-1)
        self._sphere_offset = np.array(offsets, dtype=float).reshape(-1, 3)
        self.sphere_radii = np.array(radii, dtype=float).reshape(-1)
        self.sphere_links = tuple(links)
        count = self._sphere_frame.size
        if not (self._sphere_offset.shape[0] == self.sphere_radii.size == len(self.sphere_links)
                == count):
            raise ValueError('spheres: frames, offsets, radii and links must have one entry '
                             'per sphere')
        if count and (self._sphere_frame.min() < 0 or self._sphere_frame.max() >= self.n_joints
                      or not np.all(self.sphere_radii > 0)):
            raise ValueError('spheres: frame indices must name joints and radii be > 0')
        self.sphere_radii.setflags(write=False)
        self._sphere_offset_columns = tuple(np.ascontiguousarray(self._sphere_offset[:, [b]])
                                            for b in range(3))   # (S, 1) each
        # column j of a sphere's Jacobian is zero unless the sphere moves with joint j
        self._sphere_moves = (np.arange(self.n_joints)[None, :]
                              <= self._sphere_frame[:, None]).astype(float)   # (S, n)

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
        placed = {}   # moving link -> (joint frame index, transform from that frame)
        for joint in chain:
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)
            if joint.type == 'fixed':
                fixed = fixed @ origin
                if base_to_first is not None:
                    placed[joint.child] = (len(origins) - 1, fixed.copy())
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
            placed[joint.child] = (len(origins) - 1, np.eye(4))
        if base_to_first is None:
            raise ValueError(f'no movable joint between {base_link!r} and {tool_link!r}')
        offset = np.asarray(tool_offset, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f'tool_offset must be 3 finite numbers, got {tool_offset!r}')
        tool = fixed.copy()
        tool[:3, 3] = fixed[:3, 3] + fixed[:3, :3] @ offset
        spheres = _chain_spheres(robot, placed)
        return cls(origins, axes, base_to_first, tool, names, lower, upper, vel, spheres)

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
        try:
            q = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'joint configuration must be numbers (rad), got {q!r:.80}'
                             ) from None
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

    def _frame_stack(self, q):
        """Return the joint frames and the tool frame (..., n + 1, 4, 4) for ``q`` (..., n)."""
        local = self._local_transforms(q)
        frames = np.empty(q.shape[:-1] + (self.n_joints + 1, 4, 4))
        current = self._base
        for i in range(self.n_joints):  # a chain is sequential; each step is one batch matmul
            current = frames[..., i, :, :] = current @ local[..., i, :, :]
        frames[..., -1, :, :] = current @ self._tool
        return frames

    def _frames(self, q):
        """Joint frames and the tool frame for configurations ``q`` (..., n).

        Returns
        -------
        rot : ndarray, shape (..., n + 1, 3, 3)
            Orientation of each joint frame (after its rotation) and, last, of the tool frame.
        pos : ndarray, shape (..., n + 1, 3)
            Origin of each joint frame and, last, of the tool point, in the base frame.
        """
        frames = self._frame_stack(q)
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
        return pos[..., -1, :].copy(), self._tool_jacobian(rot, pos)[1]

    def _tool_jacobian(self, rot, pos):
        """Return the world joint axes and the tool's positional Jacobian (..., 3, n).

        From ``_frames``' rotations and origins: column j is ``axis_j x (tool - origin_j)``.
        """
        axes = self._world_axes(rot)
        lever = pos[..., -1:, :] - pos[..., :-1, :]
        # (contiguous: einsum sums the coordinates of a transposed view in another order)
        return axes, np.ascontiguousarray(np.swapaxes(_cross(axes, lever), -1, -2))

    @property
    def n_spheres(self):
        """Return the number S of collision spheres."""
        return self.sphere_radii.size

    def _sphere_centres(self, frames):
        """Return the sphere centres (..., S, 3) from ``_frame_stack``'s frames (..., n + 1, 4, 4).

        ``origin + R offset``, the product summed as ``(R_0 o_0 + R_2 o_2) + R_1 o_1`` (the
        order of numpy's einsum, which this replaces: one gather of the frames instead of
        two, and no einsum).
        """
        # the frames' columns per sphere, (..., S, 4, 3): each column's coordinates contiguous
        columns = frames[..., :3, :].swapaxes(-1, -2)[..., self._sphere_frame, :, :]
        o0, o1, o2 = self._sphere_offset_columns
        return columns[..., 3, :] + ((columns[..., 0, :] * o0 + columns[..., 2, :] * o2)
                                     + columns[..., 1, :] * o1)

    def collision_spheres(self, q):
        """Return the arm's collision spheres at configurations ``q``.

        Parameters
        ----------
        q : array_like, shape (..., n)

        Returns
        -------
        centres : ndarray, shape (..., S, 3)
            Sphere centres in the base frame (m).
        radii : ndarray, shape (S,)
            Sphere radii (m), the same for every configuration.
        """
        q = self._check(q)
        return self._sphere_centres(self._frame_stack(q)), self.sphere_radii.copy()

    def fk_and_spheres(self, q):
        """Return the tool point and the collision sphere centres from one pass of the chain.

        Parameters
        ----------
        q : array_like, shape (..., n)

        Returns
        -------
        tool : ndarray, shape (..., 3)
            As :meth:`fk`.
        centres : ndarray, shape (..., S, 3)
            As :meth:`collision_spheres` (the radii are ``sphere_radii``).
        """
        q = self._check(q)
        frames = self._frame_stack(q)
        return frames[..., -1, :3, 3].copy(), self._sphere_centres(frames)

    def collision_spheres_and_jacobians(self, q):
        """Return the collision spheres and their positional Jacobians from one chain pass.

        Parameters
        ----------
        q : array_like, shape (..., n)

        Returns
        -------
        centres : ndarray, shape (..., S, 3)
        jacobians : ndarray, shape (..., S, 3, n)
            d centre / d q.
        radii : ndarray, shape (S,)
        """
        q = self._check(q)
        chain = self.chain_pass(q)
        every = np.arange(self.n_spheres)
        index = np.broadcast_to(every, q.shape[:-1] + every.shape)
        samples = np.broadcast_to(np.arange(int(np.prod(q.shape[:-1]))).reshape(
            q.shape[:-1] + (1,)), index.shape)
        jac = self.sphere_jacobians(chain, samples.reshape(-1), index.reshape(-1))
        return (chain.centres, jac.reshape(q.shape[:-1] + (self.n_spheres, 3, self.n_joints)),
                self.sphere_radii.copy())

    def chain_pass(self, q):
        """Evaluate the tool point, its Jacobian and the sphere centres in one chain pass.

        Parameters
        ----------
        q : ndarray, shape (m, n) or (n,)
            Checked configurations.

        Returns
        -------
        ChainPass
            ``tool`` (..., 3), ``jac`` (..., 3, n), ``centres`` (..., S, 3) and the joint axes
            and origins that :meth:`sphere_jacobians` needs.
        """
        frames = self._frame_stack(q)
        rot, pos = frames[..., :3, :3], frames[..., :3, 3]
        axes, jac = self._tool_jacobian(rot, pos)
        return ChainPass(pos[..., -1, :].copy(), jac, self._sphere_centres(frames),
                         axes, pos[..., :-1, :])

    def sphere_jacobians(self, chain, samples, spheres):
        """Return the Jacobians (P, 3, n) of sphere ``spheres[p]`` at sample ``samples[p]``.

        Parameters
        ----------
        chain : ChainPass
            Of configurations (m, n) (or (n,), then ``samples`` must be 0).
        samples, spheres : ndarray of int, shape (P,)
        """
        axes = chain.axes.reshape(-1, self.n_joints, 3)[samples]          # (P, n, 3)
        origins = chain.origins.reshape(-1, self.n_joints, 3)[samples]
        centres = chain.centres.reshape(-1, self.n_spheres, 3)[samples, spheres]
        jac = self._sphere_jacobians_t(axes, origins, centres, spheres)   # (P, n, 3)
        return np.ascontiguousarray(jac.transpose(0, 2, 1))

    def _sphere_jacobians_t(self, axes, origins, centres, spheres):
        """Return the transposed Jacobians J_p^T (P, n, 3) of spheres ``spheres`` (P,).

        ``axes`` and ``origins`` (P, n, 3): the world joint axes and origins of each sphere's
        sample; ``centres`` (P, 3) the spheres' centres. Row j is ``axis_j x (c - origin_j)``
        where the sphere moves with joint j, else zero.
        """
        jac = _cross(axes, centres[:, None, :] - origins)
        jac *= self._sphere_moves[spheres][..., None]
        return jac

    def sphere_normal_rows(self, chain, samples, spheres, normals, centres):
        """Return the Jacobians of :meth:`sphere_jacobians` projected on ``normals``: (P, n).

        Row p is ``normals[p] @ J_p``, its three terms summed in order (as
        ``einsum('pa,pai->pi')`` sums them), without the (P, 3, n) Jacobians.

        Parameters
        ----------
        chain : ChainPass
            Of configurations (m, n).
        samples, spheres : ndarray of int, shape (P,)
        normals : ndarray, shape (P, 3)
        centres : ndarray, shape (P, 3)
            ``chain.centres[samples, spheres]``.
        """
        jac = self._sphere_jacobians_t(chain.axes[samples], chain.origins[samples], centres,
                                       spheres)                           # (P, n, 3): J^T
        jac *= normals[:, None, :]
        return (jac[..., 0] + jac[..., 1]) + jac[..., 2]

    def skeleton(self, q):
        """Return the joint origins and the tool point, (..., n + 1, 3): the link skeleton."""
        q = self._check(q)
        return self._frames(q)[1]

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
        try:
            target = np.asarray(target, dtype=float)
        except (TypeError, ValueError):
            target = np.zeros(0)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f'IK target must be 3 finite numbers, got {target!r}')
        q = self.clip(finite_vector(q_init, self.n_joints, 'IK q_init', flatten=True))
        rest = q.copy() if q_rest is None else self.clip(
            finite_vector(q_rest, self.n_joints, 'IK q_rest'))
        axis = None if tool_axis is None else finite_vector(tool_axis, 3, 'IK tool_axis')
        if axis is not None:
            if not np.linalg.norm(axis) > 0.0:
                raise ValueError('IK tool_axis must be a non-zero direction, got (0, 0, 0)')
            axis = axis / np.linalg.norm(axis)
        for name, value in (('axis_weight', axis_weight), ('rest_gain', rest_gain)):
            if finite_float(value, f'IK {name}') < 0.0:
                raise ValueError(f'IK {name} must be >= 0, got {value!r}')
        if not finite_float(tol, 'IK tol') > 0.0:
            raise ValueError(f'IK tol must be a positive distance (m), got {tol!r}')
        if not is_integer_at_least(max_iter, 1):
            raise ValueError(f'IK max_iter must be an integer >= 1, got {max_iter!r}')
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
        if finite_float(tol, 'within_limits tol') < 0.0:
            raise ValueError(f'within_limits tol must be >= 0 (rad), got {tol!r}')
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)

    def clip(self, q):
        """Clip configurations into the joint limits (returns a new array)."""
        return np.clip(self._check(q), self.lower, self.upper)


def approach_time(current, target, velocity_limits, speed_fraction, minimum):
    """Return the duration (s) of a joint-space move at ``speed_fraction`` of the limits.

    The slowest joint sets it: ``max_j |target_j - current_j| / (speed_fraction * limit_j)``,
    and never under ``minimum`` (nor when that is not finite).

    Parameters
    ----------
    current, target, velocity_limits : array_like, shape (J,)
    speed_fraction : float
        Mean speed as a fraction of the velocity limits.
    minimum : float
        Shortest duration returned (s).

    Returns
    -------
    float
    """
    needed = np.max(np.abs(np.asarray(target, dtype=float) - np.asarray(current, dtype=float))
                    / (np.asarray(velocity_limits) * speed_fraction))
    return max(float(needed), minimum) if np.isfinite(needed) else minimum
