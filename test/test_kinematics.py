"""Kinematics: URDF vs Baxter's DH table, PyBullet, finite differences, IK, shapes and errors."""

from pathlib import Path
import subprocess
import sys

from coadapt_ros.kinematics import ArmKinematics, BAXTER_LEFT_JOINTS
from coadapt_ros.util.resources import share_path
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

# Standard DH rows (a, alpha, d, theta offset) of Baxter's left arm from the s0 frame to
# left_hand. The published d7 = 0.2295 is rounded: the URDF's 0.11355 + 0.115975 = 0.229525.
DH = [(0.069, -np.pi / 2, 0.27035, 0.0),
      (0.0, np.pi / 2, 0.0, np.pi / 2),
      (0.069, -np.pi / 2, 0.36442, 0.0),
      (0.0, np.pi / 2, 0.0, 0.0),
      (0.010, -np.pi / 2, 0.37429, 0.0),
      (0.0, np.pi / 2, 0.0, 0.0),
      (0.0, 0.0, 0.229525, 0.0)]


def dh_transform(a, alpha, d, theta):
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def dh_left_hand(q):
    """Left_hand position from the DH table, s0's frame placed as Baxter's URDF places it."""
    yaw = 0.7854
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    base = np.eye(4)
    base[:3, :3] = rz
    base[:3, 3] = np.array([0.024645, 0.219645, 0.118588]) + rz @ [0.055695, 0.0, 0.011038]
    t = base
    for (a, alpha, d, offset), qi in zip(DH, q):
        t = t @ dh_transform(a, alpha, d, qi + offset)
    return t[:3, 3]


@pytest.fixture(scope='module')
def hand_kin():
    return ArmKinematics.from_urdf(share_path('urdf', 'baxter_left_arm.urdf'),
                                   'base', 'left_hand')


def random_configs(kin, n, seed=0):
    return np.random.default_rng(seed).uniform(kin.lower, kin.upper, (n, kin.n_joints))


def test_s0_frame_matches_published_value():
    expected = np.array([0.0640, 0.2590, 0.1296])
    yaw = 0.7854
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    s0 = np.array([0.024645, 0.219645, 0.118588]) + rz @ [0.055695, 0.0, 0.011038]
    assert np.allclose(s0, expected, atol=1e-4)


def test_urdf_agrees_with_dh_table(hand_kin):
    q = random_configs(hand_kin, 200, seed=1)
    dh = np.array([dh_left_hand(qi) for qi in q])
    assert np.abs(hand_kin.fk(q) - dh).max() < 1e-6


def test_joint_names_and_limits_from_urdf(kin):
    assert kin.joint_names == BAXTER_LEFT_JOINTS
    assert np.allclose(kin.lower, [-1.70168, -2.147, -3.05418, -0.05, -3.059, -1.5708, -3.059])
    assert np.allclose(kin.upper, [1.70168, 1.047, 3.05418, 2.618, 3.059, 2.094, 3.059])
    assert np.allclose(kin.velocity_limits, [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0])


def test_fk_matches_pybullet(kin):
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(share_path('urdf', 'baxter_left_arm.urdf')),
                            useFixedBase=True, physicsClientId=client)
        infos = [pb.getJointInfo(robot, i, physicsClientId=client)
                 for i in range(pb.getNumJoints(robot, physicsClientId=client))]
        joint_index = {info[1].decode(): info[0] for info in infos}
        link_index = {info[12].decode(): info[0] for info in infos}
        for q in random_configs(kin, 25, seed=2):
            for name, value in zip(kin.joint_names, q):
                pb.resetJointState(robot, joint_index[name], value, physicsClientId=client)
            state = pb.getLinkState(robot, link_index['left_gripper'],
                                    computeForwardKinematics=True, physicsClientId=client)
            assert np.abs(np.array(state[4]) - kin.fk(q)).max() < 1e-6
            rot = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            assert np.abs(rot - kin.pose(q)[:3, :3]).max() < 1e-6
    finally:
        pb.disconnect(client)


def test_jacobian_matches_finite_differences(kin):
    q = random_configs(kin, 20, seed=3)
    eps = 1e-6
    numeric = np.stack([(kin.fk(q + eps * e) - kin.fk(q - eps * e)) / (2 * eps)
                        for e in np.eye(7)], axis=-1)
    assert np.abs(kin.jacobian(q) - numeric).max() < 1e-7


def test_fk_and_jacobian_agree_with_separate_calls(kin):
    q = random_configs(kin, 5, seed=4)
    pos, jac = kin.fk_and_jacobian(q)
    assert np.allclose(pos, kin.fk(q)) and np.allclose(jac, kin.jacobian(q))


def test_batch_shapes(kin):
    assert kin.fk(np.zeros(7)).shape == (3,)
    assert kin.fk(np.zeros((4, 5, 7))).shape == (4, 5, 3)
    assert kin.pose(np.zeros((200, 7))).shape == (200, 4, 4)
    assert kin.jacobian(np.zeros((2, 7))).shape == (2, 3, 7)
    single = kin.fk(np.full(7, 0.3))
    assert np.allclose(kin.fk(np.full((3, 7), 0.3)), single)


def test_tool_offset_moves_along_gripper_axis():
    plain = ArmKinematics.baxter_left()
    tool = ArmKinematics.baxter_left(tool_offset=(0.0, 0.0, 0.1))
    q = random_configs(plain, 10, seed=5)
    z_axis = plain.pose(q)[:, :3, 2]
    assert np.allclose(tool.fk(q) - plain.fk(q), 0.1 * z_axis)


@pytest.mark.parametrize('bad, message', [
    (np.zeros(6), 'last dimension 7'),
    (np.zeros((3, 8)), 'last dimension 7'),
    (np.array([0, 0, np.nan, 0, 0, 0, 0]), 'NaN or inf'),
    (np.array([0, 0, 0, np.inf, 0, 0, 0]), 'NaN or inf'),
    (np.float64(1.0), 'last dimension 7'),
])
def test_bad_configurations_raise(kin, bad, message):
    for method in (kin.fk, kin.pose, kin.jacobian):
        with pytest.raises(ValueError, match=message):
            method(bad)


def test_bad_tool_offset_and_urdf(tmp_path):
    with pytest.raises(ValueError, match='tool_offset'):
        ArmKinematics.baxter_left(tool_offset=(0.0, 0.1))
    with pytest.raises(ValueError, match='not found'):
        ArmKinematics.baxter_left(urdf_path=tmp_path / 'missing.urdf')
    with pytest.raises(ValueError, match='no kinematic chain'):
        ArmKinematics.from_urdf(share_path('urdf', 'baxter_left_arm.urdf'), 'base', 'nowhere')


def test_input_not_modified(kin):
    q = random_configs(kin, 3, seed=6)
    before = q.copy()
    kin.fk(q), kin.jacobian(q), kin.inverse(kin.fk(q[0]), q[1])
    assert np.array_equal(q, before)


def test_inverse_reaches_table_top_targets_pointing_down(kin):
    q_init = np.array([0.0, -0.6, -0.3, 1.6, 0.2, 0.6, 0.0])
    rng = np.random.default_rng(7)
    for target in rng.uniform([0.6, 0.0, -0.08], [0.85, 0.6, 0.15], (15, 3)):
        q, converged = kin.inverse(target, q_init, tool_axis=(0, 0, -1))
        assert converged
        assert np.linalg.norm(kin.fk(q) - target) < 1e-5
        assert kin.within_limits(q)
        assert kin.pose(q)[2, 2] < -0.95  # the gripper points down


def test_inverse_reports_unreachable_target(kin):
    q, converged = kin.inverse((3.0, 0.0, 0.0), np.zeros(7))
    assert not converged
    assert kin.within_limits(q)


def test_urdf_generator_reproduces_committed_files(tmp_path):
    """The committed URDFs are exactly what tools/make_urdf.py writes (no hand edits)."""
    before = {p.name: p.read_text() for p in (ROOT / 'urdf').glob('*.urdf')}
    subprocess.run([sys.executable, str(ROOT / 'tools' / 'make_urdf.py')], check=True)
    after = {p.name: p.read_text() for p in (ROOT / 'urdf').glob('*.urdf')}
    assert before == after


def test_table_urdf_surface_height():
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        table = pb.loadURDF(str(share_path('urdf', 'table.urdf')), useFixedBase=True,
                            physicsClientId=client)
        lo, hi = pb.getAABB(table, -1, physicsClientId=client)
        assert hi[2] == pytest.approx(-0.1, abs=2e-3)
        assert lo[1] <= -0.8 + 1e-3 and hi[1] >= 0.8 - 1e-3
    finally:
        pb.disconnect(client)


def test_general_axes_match_an_explicit_chain():
    """The non-z-axis path (any URDF) agrees with a plain product of 4x4 transforms."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(8)
    n = 4
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    origins = np.tile(np.eye(4), (n, 1, 1))
    origins[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(n, 3))).as_matrix()
    origins[:, :3, 3] = rng.normal(scale=0.2, size=(n, 3))
    base, tool = np.eye(4), np.eye(4)
    tool[:3, 3] = [0.0, 0.0, 0.1]
    chain = ArmKinematics(origins, axes, base, tool, [f'j{i}' for i in range(n)],
                          -np.pi * np.ones(n), np.pi * np.ones(n), np.ones(n))
    q = rng.uniform(-np.pi, np.pi, (6, n))
    for qi, pos in zip(q, chain.fk(q)):
        t = base.copy()
        for origin, axis, angle in zip(origins, axes, qi):
            rot = np.eye(4)
            rot[:3, :3] = Rotation.from_rotvec(axis * angle).as_matrix()
            t = t @ origin @ rot
        assert np.allclose((t @ tool)[:3, 3], pos, atol=1e-12)
    eps = 1e-6
    numeric = np.stack([(chain.fk(q + eps * e) - chain.fk(q - eps * e)) / (2 * eps)
                        for e in np.eye(n)], axis=-1)
    assert np.abs(chain.jacobian(q) - numeric).max() < 1e-7


def test_sphere_jacobians_match_finite_differences(kin):
    q = random_configs(kin, 10, seed=9)
    centres, jac, radii = kin.collision_spheres_and_jacobians(q)
    assert centres.shape == (10, kin.n_spheres, 3) and radii.shape == (kin.n_spheres,)
    assert jac.shape == (10, kin.n_spheres, 3, 7)
    assert np.allclose(centres, kin.collision_spheres(q)[0])
    eps = 1e-6
    numeric = np.stack([(kin.collision_spheres(q + eps * e)[0]
                         - kin.collision_spheres(q - eps * e)[0]) / (2 * eps)
                        for e in np.eye(7)], axis=-1)
    assert np.abs(jac - numeric).max() < 1e-7
    single = kin.collision_spheres(q[0])[0]
    assert single.shape == (kin.n_spheres, 3) and np.allclose(single, centres[0])


@pytest.mark.parametrize('kind, size', [('cylinder', (0.06, 0.27)), ('cylinder', (0.04, 0.025)),
                                        ('cylinder', (0.045, 0.12)), ('box', (0.02, 0.09, 0.02)),
                                        ('box', (0.3, 0.34, 0.8)), ('sphere', (0.05,))])
def test_cover_primitive_contains_the_primitive(kind, size):
    from coadapt_ros.kinematics import cover_primitive

    centres, radii = cover_primitive(kind, size)
    rng = np.random.default_rng(10)
    if kind == 'box':
        points = rng.uniform(-0.5, 0.5, (20000, 3)) * np.array(size)
    elif kind == 'cylinder':
        radius, length = size
        points = rng.uniform(-1, 1, (40000, 3)) * [radius, radius, 0.5 * length]
        points = points[np.hypot(points[:, 0], points[:, 1]) <= radius]
        rim = np.linspace(0, 2 * np.pi, 200)
        edge = np.column_stack([radius * np.cos(rim), radius * np.sin(rim),
                                np.full(200, 0.5 * length)])
        points = np.vstack([points, edge, edge * [1, 1, -1]])
    else:
        direction = rng.normal(size=(2000, 3))
        points = size[0] * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    outside = (np.linalg.norm(points[:, None] - centres[None], axis=2) - radii).min(axis=1)
    assert outside.max() <= 1e-12
    # not a gross over-approximation
    assert radii.max() <= (size[0] if kind == 'sphere' else 0.6 * max(size)) + 1e-12


def test_spheres_cover_every_moving_link_and_the_skeleton(kin):
    import yourdfpy

    robot = yourdfpy.URDF.load(str(share_path('urdf', 'baxter_left_arm.urdf')),
                               build_scene_graph=False, load_meshes=False)
    moving = {'left_upper_shoulder', 'left_lower_shoulder', 'left_upper_elbow',
              'left_lower_elbow', 'left_upper_forearm', 'left_lower_forearm', 'left_wrist',
              'left_hand', 'left_gripper'}
    assert set(kin.sphere_links) == moving
    q = random_configs(kin, 30, seed=11)
    centres, radii = kin.collision_spheres(q)
    # the link skeleton: joint origins and the tool point joined by segments
    skeleton = kin.skeleton(q)
    share = np.linspace(0.0, 1.0, 25)[:, None, None, None]
    points = skeleton[None, :, :-1] * (1 - share) + skeleton[None, :, 1:] * share
    points = points.transpose(1, 0, 2, 3).reshape(30, -1, 3)
    gap = np.linalg.norm(points[:, :, None] - centres[:, None], axis=3) - radii
    assert gap.min(axis=2).max() <= 0.0
    # every link's collision geometry (points on its primitives, placed by PyBullet) is inside
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(share_path('urdf', 'baxter_left_arm.urdf')), useFixedBase=True,
                           physicsClientId=client)
        infos = [pb.getJointInfo(body, i, physicsClientId=client)
                 for i in range(pb.getNumJoints(body, physicsClientId=client))]
        joints = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}
        shapes = {link.name: link.collisions[0] for link in robot.robot.links if link.collisions}
        for qi, spheres in zip(q[:10], centres[:10]):
            for name, value in zip(kin.joint_names, qi):
                pb.resetJointState(body, joints[name], value, physicsClientId=client)
            for name in moving:
                state = pb.getLinkState(body, links[name], computeForwardKinematics=True,
                                        physicsClientId=client)
                frame = np.eye(4)
                frame[:3, :3] = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                frame[:3, 3] = state[4]
                collision = shapes[name]
                geometry = collision.geometry
                if geometry.cylinder is not None:
                    r = geometry.cylinder.radius
                    corners = np.array([[x * r, y * r, z * 0.5 * geometry.cylinder.length]
                                        for x, y in ((1, 0), (0, 1), (-1, 0), (0, -1),
                                                     (0.7071, 0.7071), (-0.7071, 0.7071))
                                        for z in (-1, 0, 1)])
                else:
                    half = 0.5 * np.array(geometry.box.size)
                    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1)
                                        for z in (-1, 1)]) * half
                world = (frame @ collision.origin @ np.c_[corners, np.ones(len(corners))].T)
                world = world[:3].T
                own = np.array([link == name for link in kin.sphere_links])
                gaps = (np.linalg.norm(world[:, None] - spheres[own][None], axis=2)
                        - radii[own]).min(axis=1)
                assert gaps.max() <= 1e-6, name   # PyBullet poses are float32-accurate
    finally:
        pb.disconnect(client)


@pytest.mark.parametrize('bad', [{'a': 1}, 'abc', [[0.0] * 7, [0.0] * 6]])
def test_non_numeric_configurations_raise_value_error(kin, bad):
    for method in (kin.fk, kin.pose, kin.jacobian, kin.collision_spheres, kin.clip):
        with pytest.raises(ValueError, match='joint configuration'):
            method(bad)


def test_empty_batches_and_read_only_or_integer_input(kin):
    assert kin.fk(np.zeros((0, 7))).shape == (0, 3)
    assert kin.jacobian(np.zeros((0, 7))).shape == (0, 3, 7)
    q = random_configs(kin, 4, seed=3)
    q.setflags(write=False)
    np.testing.assert_array_equal(kin.fk(q), kin.fk(q.copy()))
    np.testing.assert_array_equal(kin.fk(np.zeros(7, dtype=int)), kin.fk(np.zeros(7)))
    assert kin.fk(list(q[0])).shape == (3,)


@pytest.mark.parametrize('kwargs, message', [
    ({'q_init': np.zeros(6)}, 'q_init must have 7 entries'),
    ({'q_init': None}, 'q_init'),
    ({'q_init': np.full(7, np.nan)}, 'q_init contains NaN'),
    ({'q_rest': np.zeros(6)}, 'q_rest must have shape'),
    ({'tool_axis': (0.0, 0.0, 0.0)}, 'non-zero direction'),
    ({'tool_axis': (0.0, np.nan, -1.0)}, 'tool_axis contains NaN'),
    ({'tool_axis': (0.0, -1.0)}, 'tool_axis must have shape'),
    ({'tol': -1e-5}, 'tol must be a positive'),
    ({'tol': float('nan')}, 'tol must be finite'),
    ({'max_iter': 0}, 'max_iter must be an integer >= 1'),
    ({'max_iter': 2.5}, 'max_iter must be an integer >= 1'),
    ({'tool_axis': (0, 0, -1), 'axis_weight': float('nan')}, 'axis_weight must be finite'),
    ({'rest_gain': -0.1}, 'rest_gain must be >= 0'),
])
def test_inverse_rejects_bad_arguments(kin, kwargs, message):
    arguments = {'q_init': np.zeros(7)}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=message):
        kin.inverse([0.6, 0.2, 0.1], **arguments)


def test_inverse_does_not_modify_read_only_input(kin):
    q = random_configs(kin, 1, seed=8)[0]
    target = kin.fk(q)
    start = kin.clip(q + 0.05)
    before = start.copy()
    start.setflags(write=False)
    solution, converged = kin.inverse(target, start)
    assert converged and np.array_equal(start, before)
    assert np.linalg.norm(kin.fk(solution) - target) < 1e-5


def test_within_limits_rejects_a_bad_tolerance(kin):
    for tol in (float('nan'), -0.1, 'a'):
        with pytest.raises(ValueError, match='tol'):
            kin.within_limits(np.zeros(7), tol=tol)
