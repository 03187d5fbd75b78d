"""Tests of the demonstration loaders (Baxter CSV, rosbag2), rest trimming and the bag writer."""

import csv

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from coadapt_ros.demonstrations import BAXTER_CSV_COLUMNS, BAXTER_LEFT_JOINTS, \
    default_demonstrations_dir, learn_imitation, load_baxter_csv, load_demonstrations, \
    load_joint_state_bag, load_recordings, TRIM_FRACTIONS, trim_all, trim_rest, \
    write_baxter_csv, write_joint_state_bag
from coadapt_ros.util.resampling import resample

TS = get_typestore(Stores.ROS2_JAZZY)
RATE = 100.0


def recording(rest_start=0.6, moving=3.0, rest_end=0.8, seed=0, joints=7):
    """Return (times, positions, onset, offset) of a movement with rest at both ends."""
    rng = np.random.default_rng(seed)
    times = np.arange(int((rest_start + moving + rest_end) * RATE)) / RATE
    u = np.clip((times - rest_start) / moving, 0.0, 1.0)
    blend = u ** 3 * (10 - 15 * u + 6 * u ** 2)
    start, goal = rng.uniform(-1, 1, joints), rng.uniform(-1, 1, joints)
    positions = start + np.outer(blend, goal - start)
    positions += rng.normal(0.0, 5e-5, positions.shape)
    return times, positions, rest_start, rest_start + moving


def write_messages(path, messages, storage=StoragePlugin.SQLITE3, topic='/joint_states',
                   msgtype='sensor_msgs/msg/JointState'):
    """Write (stamp_ns, names, positions) JointStates (or raw messages) to a bag."""
    with Writer(path, version=9, storage_plugin=storage) as writer:
        conn = writer.add_connection(topic, msgtype, typestore=TS)
        for stamp, names, positions in messages:
            if msgtype != 'sensor_msgs/msg/JointState':
                msg = TS.types[msgtype](data=str(positions))
            else:
                msg = TS.types['sensor_msgs/msg/JointState'](
                    header=TS.types['std_msgs/msg/Header'](
                        stamp=TS.types['builtin_interfaces/msg/Time'](
                            sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=''),
                    name=list(names), position=np.array(positions, float),
                    velocity=np.zeros(0), effort=np.zeros(0))
            writer.write(conn, stamp, TS.serialize_cdr(msg, msgtype))


# ---------------------------------------------------------------------- Baxter CSV
def test_csv_columns_are_picked_by_name_and_extras_ignored(tmp_path):
    times, positions, _, _ = recording()
    header = ['left_w2', 'time', 'right_s0', 'left_e1', 'left_s0', 'left_s1', 'left_e0',
              'left_w0', 'left_gripper', 'left_w1', 'endpoint_x', 'endpoint_qw']
    path = tmp_path / 'recording.csv'
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for t, q in zip(times, positions):
            row = {name: q[i] for i, name in enumerate(BAXTER_LEFT_JOINTS)}
            row.update(time=t + 12.0, right_s0=9.0, left_gripper=100.0, endpoint_x=0.7,
                       endpoint_qw=1.0)
            writer.writerow([f'{row[h]:.8f}' for h in header])
    got_times, got = load_baxter_csv(path)
    np.testing.assert_allclose(got_times, times, atol=1e-8)  # relative to the first sample
    np.testing.assert_allclose(got, positions, atol=1e-8)
    _, right = load_baxter_csv(path, joint_names=('right_s0', 'left_w2'))
    np.testing.assert_allclose(right[:, 0], 9.0)
    np.testing.assert_allclose(right[:, 1], positions[:, 6], atol=1e-8)


def test_csv_writer_round_trip_uses_the_recorder_layout(tmp_path):
    times, positions, _, _ = recording()
    path = tmp_path / 'demo.csv'
    write_baxter_csv(path, times, positions)
    with open(path) as handle:
        assert tuple(next(csv.reader(handle))) == BAXTER_CSV_COLUMNS
    got_times, got = load_baxter_csv(path)
    np.testing.assert_allclose(got_times, times, atol=1e-6)
    np.testing.assert_allclose(got, positions, atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['demo.csv']


@pytest.mark.parametrize('text, message', [
    ('', 'empty file'),
    ('time,left_s0\n0,1\n1,2\n', 'missing columns'),
    ('time,' + ','.join(BAXTER_LEFT_JOINTS) + '\n' + '0' + ',0' * 7 + '\n', 'at least 2'),
    ('time,' + ','.join(BAXTER_LEFT_JOINTS) + '\n0' + ',0' * 7 + '\n1' + ',x' * 7 + '\n',
     'non-numeric'),
    ('time,' + ','.join(BAXTER_LEFT_JOINTS) + '\n0' + ',0' * 7 + '\n1,0,0\n', 'fields'),
    ('time,' + ','.join(BAXTER_LEFT_JOINTS) + '\n1' + ',0' * 7 + '\n1' + ',0' * 7 + '\n',
     'increasing'),
    ('time,' + ','.join(BAXTER_LEFT_JOINTS) + '\n0' + ',0' * 7 + '\n1' + ',nan' * 7 + '\n',
     'NaN'),
])
def test_malformed_csv_is_rejected_with_a_clear_error(tmp_path, text, message):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_baxter_csv(path)


def test_missing_csv_is_rejected(tmp_path):
    with pytest.raises(ValueError, match='not found'):
        load_baxter_csv(tmp_path / 'nope.csv')


# ---------------------------------------------------------------------- rosbag2
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_bag_writer_and_reader_round_trip(tmp_path, storage):
    times, positions, _, _ = recording()
    bag = tmp_path / 'demo'
    write_joint_state_bag(bag, times, positions, storage=storage)
    suffix = '.mcap' if storage == 'mcap' else '.db3'
    assert (bag / 'metadata.yaml').is_file() and (bag / f'demo{suffix}').is_file()
    got_times, got = load_joint_state_bag(bag)
    np.testing.assert_allclose(got_times, times, atol=1e-9)
    np.testing.assert_array_equal(got, positions)
    # the single storage file can be read too
    np.testing.assert_array_equal(load_joint_state_bag(bag / f'demo{suffix}')[1], positions)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['demo']  # no temp folder left
    with pytest.raises(ValueError, match='exists'):
        write_joint_state_bag(bag, times, positions, storage=storage)


def test_bag_joints_are_matched_by_name(tmp_path):
    times, positions, _, _ = recording(joints=9)
    names = ('head_pan', 'left_w2', 'left_e1', 'left_s0', 'right_s0', 'left_s1', 'left_e0',
             'left_w0', 'left_w1')
    write_joint_state_bag(tmp_path / 'bag', times, positions, names)
    _, got = load_joint_state_bag(tmp_path / 'bag')
    expected = positions[:, [names.index(n) for n in BAXTER_LEFT_JOINTS]]
    np.testing.assert_array_equal(got, expected)


def test_bag_messages_without_the_joints_are_skipped_and_stamps_sorted(tmp_path):
    base = 1_700_000_000 * 10**9
    arm = [(base + k * 10**7, BAXTER_LEFT_JOINTS, np.full(7, 0.1 * k)) for k in range(5)]
    gripper = [(base + k * 10**7 + 5, ('left_gripper',), [0.5]) for k in range(5)]
    messages = [m for pair in zip(arm, gripper) for m in pair]
    messages[2], messages[4] = messages[4], messages[2]   # out of order in the bag
    write_messages(tmp_path / 'bag', messages)
    times, got = load_joint_state_bag(tmp_path / 'bag')
    np.testing.assert_allclose(times, np.arange(5) * 0.01, atol=1e-12)
    np.testing.assert_allclose(got[:, 0], 0.1 * np.arange(5))


def test_bag_topic_choice(tmp_path):
    base = 1_700_000_000 * 10**9
    msgs = [(base + k * 10**7, BAXTER_LEFT_JOINTS, np.full(7, k)) for k in range(3)]
    write_messages(tmp_path / 'a', msgs, topic='/robot/joint_states')
    assert load_joint_state_bag(tmp_path / 'a')[1].shape == (3, 7)
    with pytest.raises(ValueError, match="topic '/other'"):
        load_joint_state_bag(tmp_path / 'a', topic='/other')


def test_malformed_bags_are_rejected_with_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match='not found'):
        load_joint_state_bag(tmp_path / 'missing')
    (tmp_path / 'plain').mkdir()
    with pytest.raises(ValueError, match='not a rosbag2'):
        load_joint_state_bag(tmp_path / 'plain')
    broken = tmp_path / 'broken'
    broken.mkdir()
    (broken / 'metadata.yaml').write_text('this: [is not rosbag2 metadata\n')
    with pytest.raises(ValueError, match='broken'):
        load_joint_state_bag(broken)
    base = 1_700_000_000 * 10**9
    write_messages(tmp_path / 'strings', [(base, (), 'hello'), (base + 1, (), 'x')],
                   msgtype='std_msgs/msg/String')
    with pytest.raises(ValueError, match='no sensor_msgs/msg/JointState'):
        load_joint_state_bag(tmp_path / 'strings')
    write_messages(tmp_path / 'other_joints', [(base + k, ('head_pan',), [0.0])
                                               for k in range(3)])
    with pytest.raises(ValueError, match='fewer than 2'):
        load_joint_state_bag(tmp_path / 'other_joints')
    times, positions, _, _ = recording()
    write_joint_state_bag(tmp_path / 'cut', times, positions)
    data = (tmp_path / 'cut' / 'cut.mcap').read_bytes()
    (tmp_path / 'cut' / 'cut.mcap').write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match='cut'):
        load_joint_state_bag(tmp_path / 'cut')
    write_joint_state_bag(tmp_path / 'db', times, positions, storage='sqlite3')
    data = bytearray((tmp_path / 'db' / 'db.db3').read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = b'\x07' * 64  # a damaged page of the sqlite3 database
    (tmp_path / 'db' / 'db.db3').write_bytes(bytes(data))
    with pytest.raises(ValueError, match='db'):
        load_joint_state_bag(tmp_path / 'db')


def test_bag_writer_rejects_bad_input(tmp_path):
    times, positions, _, _ = recording()
    with pytest.raises(ValueError, match='storage'):
        write_joint_state_bag(tmp_path / 'a', times, positions, storage='rosbag1')
    with pytest.raises(ValueError, match='columns'):
        write_joint_state_bag(tmp_path / 'b', times, positions[:, :6])
    with pytest.raises(ValueError, match='increasing'):
        write_joint_state_bag(tmp_path / 'c', times[::-1], positions)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- trimming
def test_trim_rest_cuts_the_stationary_ends():
    times, positions, onset, offset = recording()
    before = positions.copy()
    trimmed_t, trimmed = trim_rest(times, positions)
    np.testing.assert_array_equal(positions, before)  # input untouched
    # the minimum-jerk onset is slow: the cut lies a little inside the movement
    assert onset < trimmed_t[0] < onset + 0.4
    assert offset - 0.4 < trimmed_t[-1] < offset
    assert trimmed.shape == (trimmed_t.shape[0], 7)
    loose_t, _ = trim_rest(times, positions, speed_threshold=0.001, smoothing=0.2)
    assert loose_t[0] < trimmed_t[0] and loose_t[-1] > trimmed_t[-1]


def test_trim_rest_ignores_a_short_twitch_thanks_to_smoothing():
    times, positions, onset, _ = recording()
    positions = positions.copy()
    positions[20] += 0.002  # one glitched sample while at rest
    assert trim_rest(times, positions, speed_threshold=0.02, smoothing=0.0)[0][0] < onset
    assert trim_rest(times, positions, speed_threshold=0.02, smoothing=0.2)[0][0] > onset
    positions[20] += 0.018  # a glitch as fast as a fraction of the peak speed
    assert trim_rest(times, positions, smoothing=0.0)[0][0] < onset
    assert trim_rest(times, positions, smoothing=0.2)[0][0] > onset


@pytest.mark.parametrize('kwargs, message', [
    (dict(speed_threshold=-1.0), 'speed_threshold'),
    (dict(smoothing=np.nan), 'smoothing'),
])
def test_trim_rest_rejects_bad_settings(kwargs, message):
    times, positions, _, _ = recording()
    with pytest.raises(ValueError, match=message):
        trim_rest(times, positions, **kwargs)


def test_trim_rest_rejects_a_recording_that_never_moves():
    times = np.arange(100) / RATE
    with pytest.raises(ValueError, match='never moves'):
        trim_rest(times, np.zeros((100, 7)))
    with pytest.raises(ValueError, match='do not match'):
        trim_rest(times, np.zeros((99, 7)))


# ---------------------------------------------------------------------- whole data sets
def test_load_demonstrations_from_mixed_folders(tmp_path):
    (tmp_path / 'set' / 'nested').mkdir(parents=True)
    sources = []
    for i, kind in enumerate(['mcap', 'sqlite3', 'csv']):
        times, positions, onset, offset = recording(seed=i)
        sources.append(positions)
        if kind == 'csv':
            write_baxter_csv(tmp_path / 'set' / 'nested' / 'c.csv', times, positions)
        else:
            write_joint_state_bag(tmp_path / 'set' / f'{kind}_bag', times, positions,
                                  storage=kind)
    (tmp_path / 'set' / 'notes.txt').write_text('ignored')
    demos = load_demonstrations(tmp_path / 'set')
    assert len(demos) == 3
    for demo in demos:
        assert demo.shape[1] == 7
        assert 230 < demo.shape[0] < 300  # the 3 s moving, less its slowest 10 % of speed
    # sorted by path: mcap_bag, nested/c.csv, sqlite3_bag
    starts = [s[int(0.6 * RATE)] for s in (sources[0], sources[2], sources[1])]
    for demo, start in zip(demos, starts):
        np.testing.assert_allclose(demo[0], start, atol=0.03)  # 15 % of peak: ~1.3 % of a move
    single = load_demonstrations(str(tmp_path / 'set' / 'nested' / 'c.csv'))
    np.testing.assert_array_equal(single[0], demos[1])
    both = load_demonstrations([tmp_path / 'set' / 'mcap_bag', tmp_path / 'set' / 'nested'])
    assert len(both) == 2
    # a bare storage file (no metadata.yaml next to it) is found in a folder too
    (tmp_path / 'bare').mkdir()
    (tmp_path / 'set' / 'mcap_bag' / 'mcap_bag.mcap').rename(tmp_path / 'bare' / 'x.mcap')
    np.testing.assert_array_equal(load_demonstrations(tmp_path / 'bare')[0], demos[0])


def test_load_demonstrations_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match='not found'):
        load_demonstrations(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(ValueError, match='no demonstrations'):
        load_demonstrations(tmp_path / 'empty')
    (tmp_path / 'x.txt').write_text('hi')
    with pytest.raises(ValueError, match='not a .csv'):
        load_demonstrations(tmp_path / 'x.txt')
    still = tmp_path / 'still'
    still.mkdir()
    write_baxter_csv(still / 'still.csv', np.arange(50) / RATE, np.zeros((50, 7)))
    with pytest.raises(ValueError, match='still.csv.*never moves'):
        load_demonstrations(still)


def test_shipped_demonstrations_load():
    folder = default_demonstrations_dir()
    bags = sorted(p for p in folder.iterdir() if (p / 'metadata.yaml').is_file())
    assert 20 <= len(bags) <= 50
    demos = load_demonstrations()
    assert len(demos) == len(bags)
    for demo in demos:
        assert demo.ndim == 2 and demo.shape[1] == 7 and demo.shape[0] > 200  # > 2 s moving
    # recorded joint names are exactly the left arm's
    from rosbags.highlevel import AnyReader
    with AnyReader([bags[0]], default_typestore=TS) as reader:
        conn, _, raw = next(iter(reader.messages()))
        assert conn.topic == '/joint_states'
        assert tuple(reader.deserialize(raw, conn.msgtype).name) == BAXTER_LEFT_JOINTS


# ---------------------------------------------------------------------- trimming and learning
def ramped_recording(duration, rest=1.5, seed=0):
    """Return a movement whose pace creeps up and down slowly, ``duration`` s, rest both ends."""
    rng = np.random.default_rng(seed)
    times = np.arange(int((2 * rest + duration) * RATE)) / RATE
    u = np.clip((times - rest) / duration, 0.0, 1.0)
    progress = u ** 4 * (35 - 84 * u + 70 * u ** 2 - 20 * u ** 3)    # flat 3rd-order ends
    start, goal = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    positions = start + np.outer(progress, goal - start)
    return times, positions + rng.normal(0.0, 5e-5, positions.shape)


def test_trimming_does_not_depend_on_the_recordings_speed():
    """The same movement recorded at half the speed is cut at the same points of its path."""
    fast_t, fast_q = ramped_recording(3.0)
    slow_t, slow_q = ramped_recording(6.0)
    np.testing.assert_allclose(fast_q[0], slow_q[0])          # same path, another pace
    _, fast = trim_rest(fast_t, fast_q)
    _, slow = trim_rest(slow_t, slow_q)
    span = np.abs(fast_q[-1] - fast_q[0]).max()
    for end in (0, -1):
        assert np.abs(fast[end] - slow[end]).max() < 0.003 * span
    # a fixed threshold in rad/s cuts the slow one at another point of its path
    _, fast_abs = trim_rest(fast_t, fast_q, speed_threshold=0.3)
    _, slow_abs = trim_rest(slow_t, slow_q, speed_threshold=0.3)
    assert np.abs(fast_abs[0] - slow_abs[0]).max() > 0.015 * span
    # a heavier trim cuts more, and still only the slow ends
    _, heavy = trim_rest(fast_t, fast_q, speed_fraction=0.3)
    assert len(heavy) < len(fast) and len(heavy) > 0.5 * 3.0 * RATE


@pytest.mark.parametrize('kwargs, message', [
    (dict(speed_fraction=0.0), 'speed_fraction'),
    (dict(speed_fraction=1.0), 'speed_fraction'),
    (dict(min_speed=-1.0), 'min_speed'),
    (dict(speed_threshold=-0.1), 'speed_threshold'),
    (dict(smoothing=-1.0), 'smoothing'),
])
def test_trim_rest_rejects_bad_fractions(kwargs, message):
    times, positions, _, _ = recording()
    with pytest.raises(ValueError, match=message):
        trim_rest(times, positions, **kwargs)


def test_learn_imitation_chooses_trimming_and_regularisation(tmp_path, kin):
    from coadapt_ros.synthetic.demo_generator import generate_demonstrations, write_demonstrations
    write_demonstrations(generate_demonstrations(8, seed=21, kin=kin), tmp_path / 'set',
                         csv=True)
    recordings = [r for r in load_recordings(tmp_path / 'set') if r[0].suffix == '.csv']
    assert len(recordings) == 8
    model = learn_imitation(recordings=recordings)
    sel = model.selection
    assert sel['rest_speed_fraction'] in TRIM_FRACTIONS and sel['demonstrations'] == 8
    scores = sel['cv_error_by_fraction']
    assert sorted(map(float, scores)) == sorted(TRIM_FRACTIONS)
    assert sel['cv_error_median'] == pytest.approx(min(scores.values()))
    assert scores[str(sel['rest_speed_fraction'])] == pytest.approx(sel['cv_error_median'])
    # the model is the ProMP of the demonstrations trimmed with the chosen fraction
    demos = trim_all(recordings, speed_fraction=sel['rest_speed_fraction'])
    np.testing.assert_allclose(model.mean_weights,
                               np.mean([model.fit_weights(resample(d, 200))[0]
                                        for d in demos], axis=0))
    assert model.n_demonstrations == 8 and model.n_basis == 10 and model.n_steps == 200
    fixed = learn_imitation(recordings=recordings, speed_fractions=0.05, shrinkage=0.0)
    assert fixed.selection['rest_speed_fraction'] == 0.05 and fixed.shrinkage_used == 0.0
    # from paths, as imitation_node calls it
    from_paths = learn_imitation(tmp_path / 'set', speed_fractions=0.05, shrinkage=0.0)
    assert from_paths.n_demonstrations == 16                  # the bags and the CSVs
    with pytest.raises(ValueError, match='speed_fractions'):
        learn_imitation(recordings=recordings, speed_fractions=[0.0])
    two = learn_imitation(recordings=recordings[:2])          # nothing to hold out
    assert two.selection['rest_speed_fraction'] == 0.15 and two.n_demonstrations == 2
    assert 'cv_error_median' not in two.selection
    with pytest.raises(ValueError, match='not found'):
        learn_imitation(tmp_path / 'missing')


HEADER = 'time,' + ','.join(BAXTER_LEFT_JOINTS)


@pytest.mark.parametrize('text, message', [
    (HEADER + '\n', 'at least 2 data rows, got 0'),            # header only
    (HEADER + '\n\n\n', 'at least 2 data rows, got 0'),
    ('time,' + ','.join(BAXTER_LEFT_JOINTS[:-1]) + '\n0' + ',0' * 6 + '\n1' + ',0' * 6 + '\n',
     r"missing columns \['left_w2'\]"),
    (HEADER + '\n0' + ',0' * 7 + '\n2' + ',0' * 7 + '\n1' + ',0' * 7 + '\n', 'increasing'),
    (HEADER + '\n0' + ',0' * 7 + '\n1' + ',inf' * 7 + '\n', 'NaN or inf'),
    (HEADER + '\nnan' + ',0' * 7 + '\n1' + ',0' * 7 + '\n', 'NaN or inf'),
    ('time,' + HEADER + '\n0,0' + ',0' * 7 + '\n1,1' + ',0' * 7 + '\n', 'more than once'),
])
def test_more_malformed_csv_is_rejected_naming_the_file(tmp_path, text, message):
    path = tmp_path / 'recording.csv'
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as error:
        load_baxter_csv(path)
    assert 'recording.csv' in str(error.value)


def test_csv_with_a_byte_order_mark_loads_and_binary_csv_is_named(tmp_path):
    rows = HEADER + '\n0' + ',0.5' * 7 + '\n1' + ',0.25' * 7 + '\n'
    plain, marked = tmp_path / 'plain.csv', tmp_path / 'marked.csv'
    plain.write_text(rows)
    marked.write_bytes(b'\xef\xbb\xbf' + rows.encode())   # as spreadsheets save UTF-8
    for got, expected in zip(load_baxter_csv(marked), load_baxter_csv(plain)):
        np.testing.assert_array_equal(got, expected)
    binary = tmp_path / 'binary.csv'
    binary.write_bytes(b'\xff\xfe\x00\x01garbage')
    with pytest.raises(ValueError, match='binary.csv: not a CSV text file'):
        load_baxter_csv(binary)
    with pytest.raises(ValueError, match='single string'):
        load_baxter_csv(plain, joint_names='left_s0')


@pytest.mark.parametrize('kwargs, message', [
    (dict(smoothing='a'), 'smoothing must be a number'),
    (dict(smoothing=None), 'smoothing must be a number'),
    (dict(speed_threshold='fast'), 'speed_threshold must be a number'),
    (dict(speed_fraction=None), 'speed_fraction must be a number'),
    (dict(min_speed=float('inf')), 'min_speed must be finite'),
])
def test_trim_rest_rejects_settings_that_are_not_numbers(kwargs, message):
    times, positions, _, _ = recording()
    with pytest.raises(ValueError, match=message):
        trim_rest(times, positions, **kwargs)


def test_trim_rest_rejects_non_numeric_series_and_keeps_read_only_input():
    times, positions, _, _ = recording()
    with pytest.raises(ValueError, match='arrays of numbers'):
        trim_rest('abc', positions)
    with pytest.raises(ValueError, match='do not match'):
        trim_rest(times, positions[:, 0])
    with pytest.raises(ValueError, match='at least 2 samples'):
        trim_rest([], np.zeros((0, 7)))
    frozen_t, frozen_q = times.copy(), positions.copy()
    frozen_t.setflags(write=False)
    frozen_q.setflags(write=False)
    cut_t, cut_q = trim_rest(frozen_t, frozen_q)
    np.testing.assert_array_equal(frozen_q, positions)
    cut_q[0] += 1.0   # the result is a copy, not a view of the input
    np.testing.assert_array_equal(frozen_q, positions)


def test_csv_writer_refuses_fill_values_its_reader_would_reject(tmp_path):
    path = tmp_path / 'out.csv'
    times, positions = [0.0, 1.0], np.zeros((2, 7))
    with pytest.raises(ValueError, match='fill value of .left_gripper. must be finite'):
        write_baxter_csv(path, times, positions, fill={'left_gripper': np.nan})
    with pytest.raises(ValueError, match='must be a number'):
        write_baxter_csv(path, times, positions, fill={'left_gripper': 'open'})
    with pytest.raises(ValueError, match=r"does not write: \['bogus'\]"):
        write_baxter_csv(path, times, positions, fill={'bogus': 1.0})
    assert not path.exists()
    write_baxter_csv(path, times, positions, fill={'right_s0': 0.5})
    assert load_baxter_csv(path)[1].shape == (2, 7)


def test_load_demonstrations_rejects_paths_that_are_not_paths(tmp_path):
    for bad in ([None], [3], ['']):
        with pytest.raises(ValueError, match='must be files or folders'):
            load_demonstrations(bad)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(ValueError, match='no demonstrations'):
        load_demonstrations(tmp_path / 'empty')
