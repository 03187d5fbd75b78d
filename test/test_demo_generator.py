"""Tests of the demonstration generator: table-top transfers, joint-limit awareness, CLI."""

import numpy as np
import pytest

from coadapt_ros.synthetic.demo_generator import generate_demonstrations, main, TABLE_Z
from coadapt_ros.demonstrations import BAXTER_ENDPOINT_COLUMNS, load_baxter_csv, \
    load_demonstrations, load_joint_state_bag, smoothed_speed


@pytest.fixture(scope='module')
def demos(kin):
    return generate_demonstrations(4, seed=3, kin=kin)


def test_demonstrations_are_table_top_transfers(kin, demos):
    for times, positions in demos:
        assert positions.shape == (times.shape[0], 7)
        np.testing.assert_allclose(np.diff(times), 0.01)        # 100 Hz
        assert 5.8 - 0.02 < times[-1] < 13.2                   # as real transfers
        tool = kin.fk(positions)
        start, goal = tool[0], tool[-1]
        assert 0.59 < start[0] < 0.91 and 0.39 < start[1] < 0.66
        assert 0.59 < goal[0] < 0.91 and -0.06 < goal[1] < 0.11
        for end in (start, goal):                              # near the table at both ends
            assert 0.015 < end[2] - TABLE_Z < 0.065
        lift = tool[:, 2].max() - max(start[2], goal[2])
        assert 0.04 < lift < 0.26                              # lifted mid-way
        assert tool[:, 2].min() > TABLE_Z + 0.01               # never touches the table


def test_demonstrations_rest_at_both_ends_and_respect_the_limits(kin, demos):
    for times, positions in demos:
        for rest in (positions[:40], positions[-40:]):          # the first and last 0.4 s
            assert np.ptp(rest, axis=0).max() < 0.01           # the hand settles, a little
        peak = smoothed_speed(times, positions).max()
        slow = smoothed_speed(times, positions) < 0.05 * peak
        assert slow[:40].all() and slow[-40:].all()
        assert np.all(kin.within_limits(positions))
        speed = np.abs(np.gradient(positions, times, axis=0))
        smooth_speed = np.abs(np.diff(positions[::5], axis=0)) / 0.05
        assert np.all(smooth_speed <= kin.velocity_limits)
        assert speed.max() < 2.0
        # continuous joint path: no IK branch switch between samples
        assert np.abs(np.diff(positions, axis=0)).max() < 0.02


def test_demonstrations_vary_and_are_reproducible(kin, demos):
    again = generate_demonstrations(2, seed=3, kin=kin)
    for (t1, q1), (t2, q2) in zip(again, demos):
        np.testing.assert_array_equal(q1, q2)
    durations = [t[-1] for t, _ in demos]
    assert np.ptp(durations) > 0.05
    starts = np.array([q[0] for _, q in demos])
    assert np.ptp(starts, axis=0).max() > 0.05
    other = generate_demonstrations(1, seed=4, kin=kin)
    assert not np.allclose(other[0][1][0], demos[0][1][0])
    with pytest.raises(ValueError, match='count'):
        generate_demonstrations(0, seed=1, kin=kin)


def test_command_writes_bags_and_csvs(tmp_path, capsys):
    out = tmp_path / 'demos'
    assert main(['--output', str(out), '--count', '2', '--seed', '5', '--csv',
                 '--storage', 'sqlite3']) == 0
    assert 'wrote 2' in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ['demo_000', 'demo_000.csv',
                                                     'demo_001', 'demo_001.csv']
    assert (out / 'demo_000' / 'demo_000.db3').is_file()
    t_bag, q_bag = load_joint_state_bag(out / 'demo_001')
    t_csv, q_csv = load_baxter_csv(out / 'demo_001.csv')
    # the recorder layout with the endpoint pose columns after time
    header = (out / 'demo_001.csv').read_text().splitlines()[0].split(',')
    assert tuple(header[:8]) == ('time',) + BAXTER_ENDPOINT_COLUMNS
    assert header[8] == 'left_s0' and header[-1] == 'right_gripper'
    _, pose = load_baxter_csv(out / 'demo_001.csv', joint_names=BAXTER_ENDPOINT_COLUMNS)
    from coadapt_ros.kinematics import ArmKinematics
    np.testing.assert_allclose(pose[:, :3], ArmKinematics.baxter_left().fk(q_csv), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(pose[:, 3:], axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(q_bag, q_csv, atol=1e-6)
    np.testing.assert_allclose(t_bag, t_csv, atol=1e-6)
    assert len(load_demonstrations(out)) == 4                 # the bags and the CSVs
    with pytest.raises(SystemExit):                            # refuses to overwrite
        main(['--output', str(out), '--count', '1'])
    assert 'exists' in capsys.readouterr().err


def test_recordings_look_like_a_persons(kin):
    """Slow ramps, long variable rests and uneven pace: what makes trimming matter."""
    demos = generate_demonstrations(6, seed=8, kin=kin)
    durations = np.array([t[-1] for t, _ in demos])
    assert np.ptp(durations) > 1.0                             # 5.8-13.2 s, not all ~10 s
    rests, ramps, dips = [], [], 0
    for times, positions in demos:
        speed = smoothed_speed(times, positions)
        peak = speed.max()
        moving = np.flatnonzero(speed > 0.05 * peak)
        fast = np.flatnonzero(speed > 0.5 * peak)
        rests.append(times[moving[0]])
        ramps.append(times[fast[0]] - times[moving[0]])        # creeping up to half speed
        inner = speed[fast[0]:fast[-1] + 1]
        dips += bool(inner.min() < 0.5 * peak)                 # slowed down mid-way
    assert min(rests) > 0.35 and np.ptp(rests) > 0.5
    assert min(ramps) > 0.25 and max(ramps) > 1.0              # no step into motion
    assert dips >= 1
