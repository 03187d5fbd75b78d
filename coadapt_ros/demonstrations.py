"""Kinesthetic demonstrations: Baxter joint-recorder CSV and rosbag2 JointState recordings.

Loaders pick joints by name (extra columns or joints are ignored), trim the stationary onset
and offset that every kinesthetic recording has (at a fraction of each recording's own peak
speed, so the cut does not depend on how fast the person moved), and return trajectories
sampled evenly in time, ready for :meth:`coadapt_ros.promp.ProMP.fit`.
:func:`learn_imitation` is the one entry point from recordings to a fitted ProMP: it chooses
the trimming and the ProMP's covariance regularisation by held-out conditioning error. A
writer produces rosbag2 recordings of ``sensor_msgs/msg/JointState`` (MCAP or sqlite3) with
the ``rosbags`` typestore, no rclpy.
"""

import csv
import io
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from coadapt_ros.util.fileio import atomic_write_text
from coadapt_ros.kinematics import BAXTER_LEFT_JOINTS
from coadapt_ros.util.resampling import resample
from coadapt_ros.util.resources import share_path
from coadapt_ros.util.validation import finite_float

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
BAXTER_RIGHT_JOINTS = tuple(name.replace('left_', 'right_') for name in BAXTER_LEFT_JOINTS)
#: Column order of Baxter's joint recorder (``joint_recorder.py``): time, left arm and gripper,
#: right arm and gripper.
BAXTER_CSV_COLUMNS = (('time',) + BAXTER_LEFT_JOINTS + ('left_gripper',) +
                      BAXTER_RIGHT_JOINTS + ('right_gripper',))
#: Endpoint pose columns some recorders put after ``time``: position (m) and quaternion.
BAXTER_ENDPOINT_COLUMNS = ('left_pos_x', 'left_pos_y', 'left_pos_z', 'left_ori_x', 'left_ori_y',
                           'left_ori_z', 'left_ori_w')
_PREFERRED_TOPICS = ('/joint_states', '/robot/joint_states')
#: Default rest threshold of :func:`trim_rest`, as a fraction of each recording's peak speed.
REST_SPEED_FRACTION = 0.15
#: Slower than this (rad/s, joint-space norm, smoothed over 0.1 s) is never movement.
MIN_MOVING_SPEED = 0.01
#: Rest-trimming fractions :func:`learn_imitation` chooses from.
TRIM_FRACTIONS = (0.02, 0.05, 0.1, 0.15, 0.2)


def default_demonstrations_dir():
    """Return the folder of the demonstrations shipped with the package (data/demonstrations)."""
    return share_path('data', 'demonstrations')


def _typestore():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


def _check_names(joint_names):
    if isinstance(joint_names, str):
        raise ValueError(f'joint_names must be a sequence of names, got the single string '
                         f'{joint_names!r}')
    names = tuple(joint_names)
    if not names or len(set(names)) != len(names):
        raise ValueError(f'joint_names must be distinct names, got {joint_names!r}')
    return names


# ---------------------------------------------------------------------- time series helpers
def _check_series(times, positions):
    try:
        times = np.array(times, dtype=float)
        positions = np.array(positions, dtype=float)
    except (TypeError, ValueError):
        raise ValueError('times (N,) and positions (N, d) must be arrays of numbers') from None
    if times.ndim != 1 or positions.ndim != 2 or positions.shape[0] != times.shape[0]:
        raise ValueError(f'times (N,) and positions (N, d) do not match: shapes '
                         f'{times.shape} and {positions.shape}')
    if times.shape[0] < 2:
        raise ValueError(f'a recording needs at least 2 samples, got {times.shape[0]}')
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(positions))):
        raise ValueError('times or positions contain NaN or inf')
    if np.any(np.diff(times) <= 0.0):
        raise ValueError('times must be strictly increasing')
    return times, positions


def _moving_average(values, window):
    """Centred moving average of (N,) ``values`` over ``window`` samples (edges shrink)."""
    if window <= 1:
        return values
    kernel = np.ones(window)
    sums = np.convolve(values, kernel, mode='same')
    counts = np.convolve(np.ones_like(values), kernel, mode='same')
    return sums / counts


def smoothed_speed(times, positions, smoothing=0.1):
    """Joint-space speed of a recording after a centred moving average of its velocity.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing sample times (s).
    positions : array_like, shape (N, d)
        Joint positions (rad).
    smoothing : float
        Length (s) of the moving-average window applied to the velocity; 0 disables it.

    Returns
    -------
    ndarray, shape (N,)
        ``|dq/dt|`` (rad/s, Euclidean norm over the joints).
    """
    times, positions = _check_series(times, positions)
    smoothing = finite_float(smoothing, 'smoothing')
    if not np.isfinite(smoothing) or smoothing < 0.0:
        raise ValueError(f'smoothing must be a non-negative number of seconds, '
                         f'got {smoothing!r}')
    velocity = np.gradient(positions, times, axis=0)
    window = int(round(smoothing / float(np.median(np.diff(times)))))
    # smooth the velocity vector, not its norm: encoder noise then averages out
    smoothed = np.column_stack([_moving_average(velocity[:, j], window)
                                for j in range(velocity.shape[1])])
    return np.linalg.norm(smoothed, axis=1)


def trim_rest(times, positions, speed_threshold=None, smoothing=0.1,
              speed_fraction=REST_SPEED_FRACTION, min_speed=MIN_MOVING_SPEED):
    """Cut the stationary onset and offset of a recording.

    The joint velocity is smoothed with a centred moving average (so encoder noise averages
    out); the samples from the first to the last one whose smoothed joint-space speed
    ``|dq/dt|`` exceeds the threshold are kept. By default the threshold is a fraction of the
    recording's own peak speed, so where the cut falls along the movement does not depend on
    how fast the person moved: the same movement recorded twice as slowly is cut at the same
    points of its path.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing sample times (s).
    positions : array_like, shape (N, d)
        Joint positions (rad).
    speed_threshold : float, optional
        A fixed threshold (rad/s, Euclidean norm over the joints) instead of the fraction.
    smoothing : float
        Length (s) of the moving-average window applied to the velocity; 0 disables it.
    speed_fraction : float in (0, 1)
        Threshold as a fraction of the peak smoothed speed (when ``speed_threshold`` is
        ``None``).
    min_speed : float
        Floor of the threshold (rad/s): slower is encoder noise or the hand settling, never
        movement; a recording whose peak is below it never moves.

    Returns
    -------
    times : ndarray, shape (M,)
    positions : ndarray, shape (M, d)
        The moving part (copies), M >= 2.
    """
    times, positions = _check_series(times, positions)
    if speed_threshold is not None:
        speed_threshold = finite_float(speed_threshold, 'speed_threshold')
    speed_fraction = finite_float(speed_fraction, 'speed_fraction')
    min_speed = finite_float(min_speed, 'min_speed')
    if speed_threshold is not None and (not np.isfinite(speed_threshold) or
                                        speed_threshold < 0.0):
        raise ValueError(f'speed_threshold must be a non-negative number, '
                         f'got {speed_threshold!r}')
    if not np.isfinite(speed_fraction) or not 0.0 < speed_fraction < 1.0:
        raise ValueError(f'speed_fraction must be in (0, 1), got {speed_fraction!r}')
    if not np.isfinite(min_speed) or min_speed < 0.0:
        raise ValueError(f'min_speed must be a non-negative number, got {min_speed!r}')
    speed = smoothed_speed(times, positions, smoothing)
    if speed_threshold is None:
        if speed.max() <= min_speed:
            raise ValueError(f'the recording never moves faster than {min_speed} rad/s '
                             '(nothing left after trimming the rest)')
        speed_threshold = max(speed_fraction * float(speed.max()), min_speed)
    moving = np.flatnonzero(speed > speed_threshold)
    if moving.size == 0 or moving[-1] == moving[0]:
        raise ValueError(f'the recording never moves faster than {speed_threshold} rad/s '
                         '(nothing left after trimming the rest)')
    keep = slice(moving[0], moving[-1] + 1)
    return times[keep].copy(), positions[keep].copy()


# ---------------------------------------------------------------------- Baxter CSV
def load_baxter_csv(path, joint_names=BAXTER_LEFT_JOINTS):
    """Read a CSV written by Baxter's joint recorder.

    Parameters
    ----------
    path : str or Path
        CSV file with a header row containing ``time`` and every name in ``joint_names``;
        other columns (the other arm, grippers, endpoint poses) are ignored.
    joint_names : sequence of str
        Joints to read, in the order of the returned columns.

    Returns
    -------
    times : ndarray, shape (N,)
        Seconds from the first sample.
    positions : ndarray, shape (N, len(joint_names))
    """
    path = Path(path)
    names = _check_names(joint_names)
    if not path.is_file():
        raise ValueError(f'CSV file not found: {path}')
    try:   # utf-8-sig: a spreadsheet's byte-order mark is not part of the first column name
        with open(path, newline='', encoding='utf-8-sig') as handle:
            rows = list(csv.reader(handle))
    except (UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f'{path}: not a CSV text file ({err})') from None
    rows = [row for row in rows if row and any(cell.strip() for cell in row)]
    if not rows:
        raise ValueError(f'{path}: empty file, expected a header row')
    header = [cell.strip() for cell in rows[0]]
    missing = [name for name in ('time',) + names if name not in header]
    if missing:
        raise ValueError(f'{path}: missing columns {missing} (header: {header})')
    doubled = [name for name in ('time',) + names if header.count(name) > 1]
    if doubled:
        raise ValueError(f'{path}: columns {doubled} appear more than once (which to read?)')
    columns = [header.index(name) for name in ('time',) + names]
    values = np.empty((len(rows) - 1, len(columns)))
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ValueError(f'{path}, line {line}: {len(row)} fields, header has '
                             f'{len(header)}')
        try:
            values[line - 2] = [float(row[c]) for c in columns]
        except ValueError:
            raise ValueError(f'{path}, line {line}: non-numeric value') from None
    if values.shape[0] < 2:
        raise ValueError(f'{path}: needs at least 2 data rows, got {values.shape[0]}')
    try:
        times, positions = _check_series(values[:, 0], values[:, 1:])
    except ValueError as err:
        raise ValueError(f'{path}: {err}') from None
    return times - times[0], positions


def write_baxter_csv(path, times, positions, joint_names=BAXTER_LEFT_JOINTS, fill=None,
                     endpoint=None):
    """Write a recording in the Baxter joint-recorder CSV layout (atomically).

    Parameters
    ----------
    path : str or Path
        Destination file.
    times : array_like, shape (N,)
    positions : array_like, shape (N, len(joint_names))
    joint_names : sequence of str
        Names of the columns of ``positions``; all must be in :data:`BAXTER_CSV_COLUMNS`.
    fill : dict, optional
        Constant values for the other columns (default 0, grippers 100 = open).
    endpoint : array_like, shape (N, 7), optional
        The left tool pose per sample (x, y, z in m, then the quaternion x, y, z, w); written
        as the :data:`BAXTER_ENDPOINT_COLUMNS` right after ``time``, as some recorders do.
    """
    names = _check_names(joint_names)
    times, positions = _check_series(times, positions)
    if positions.shape[1] != len(names):
        raise ValueError(f'positions have {positions.shape[1]} columns, '
                         f'joint_names {len(names)}')
    unknown = [name for name in names if name not in BAXTER_CSV_COLUMNS]
    if unknown:
        raise ValueError(f'not Baxter recorder columns: {unknown}')
    constants = {'left_gripper': 100.0, 'right_gripper': 100.0}
    fill = {} if fill is None else fill
    if not isinstance(fill, dict):
        raise ValueError(f'fill must be a mapping column -> number, got {type(fill).__name__}')
    unknown = sorted(str(column) for column in fill if column not in BAXTER_CSV_COLUMNS)
    if unknown:
        raise ValueError(f'fill names columns the recorder does not write: {unknown}')
    constants.update({column: finite_float(value, f'fill value of {column!r}')
                      for column, value in fill.items()})
    columns = BAXTER_CSV_COLUMNS
    if endpoint is not None:
        endpoint = np.array(endpoint, dtype=float)
        if endpoint.shape != (times.shape[0], 7) or not np.all(np.isfinite(endpoint)):
            raise ValueError(f'endpoint must be finite with shape ({times.shape[0]}, 7), '
                             f'got {endpoint.shape}')
        columns = columns[:1] + BAXTER_ENDPOINT_COLUMNS + columns[1:]
    table = np.empty((times.shape[0], len(columns)))
    for c, column in enumerate(columns):
        table[:, c] = constants.get(column, 0.0)
    table[:, 0] = times - times[0]
    if endpoint is not None:
        table[:, 1:8] = endpoint
    for j, name in enumerate(names):
        table[:, columns.index(name)] = positions[:, j]
    path = Path(path)
    buffer = io.StringIO(newline='')
    writer = csv.writer(buffer)
    writer.writerow(columns)
    for row in table:
        writer.writerow([f'{v:.6f}' for v in row])
    atomic_write_text(path, buffer.getvalue())


# ---------------------------------------------------------------------- rosbag2
def is_rosbag2(path):
    """Whether ``path`` is a rosbag2 folder (with metadata.yaml) or a .mcap/.db3 file."""
    path = Path(path)
    if path.is_dir():
        return (path / 'metadata.yaml').is_file()
    return path.is_file() and path.suffix in ('.mcap', '.db3')


def _pick_connections(connections, topic, path):
    states = [c for c in connections if c.msgtype == JOINT_STATE_TYPE]
    if topic is not None:
        chosen = [c for c in states if c.topic == topic]
        if not chosen:
            raise ValueError(f'{path}: no {JOINT_STATE_TYPE} on topic {topic!r} '
                             f'(found {sorted({c.topic for c in states})})')
        return chosen
    topics = sorted({c.topic for c in states})
    if not topics:
        raise ValueError(f'{path}: no {JOINT_STATE_TYPE} messages in the bag')
    if len(topics) > 1:
        preferred = [t for t in _PREFERRED_TOPICS if t in topics]
        if not preferred:
            raise ValueError(f'{path}: several JointState topics {topics}; pass topic=')
        topics = preferred[:1]
    return [c for c in states if c.topic == topics[0]]


def load_joint_state_bag(path, joint_names=BAXTER_LEFT_JOINTS, topic=None):
    """Read joint positions by name from a rosbag2 recording of sensor_msgs/JointState.

    Parameters
    ----------
    path : str or Path
        A rosbag2 folder (sqlite3 or MCAP) or a single .db3/.mcap file.
    joint_names : sequence of str
        Joints to read, in the order of the returned columns. Messages that lack any of them
        (e.g. separate gripper states) are skipped.
    topic : str, optional
        JointState topic; default the only one, else ``/joint_states`` or
        ``/robot/joint_states``.

    Returns
    -------
    times : ndarray, shape (N,)
        Seconds from the first used message (header stamps; bag time where a stamp is 0).
    positions : ndarray, shape (N, len(joint_names))
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    path = Path(path)
    names = _check_names(joint_names)
    if not path.exists():
        raise ValueError(f'rosbag2 recording not found: {path}')
    if not is_rosbag2(path):
        raise ValueError(f'{path} is not a rosbag2 recording (no metadata.yaml, .mcap or .db3)')
    stamps, rows = [], []
    try:
        with AnyReader([path], default_typestore=_typestore()) as reader:
            connections = _pick_connections(reader.connections, topic, path)
            for connection, bag_time, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, connection.msgtype)
                index = {name: i for i, name in enumerate(msg.name)}
                if any(name not in index for name in names):
                    continue
                if len(msg.position) != len(msg.name):
                    raise ValueError(f'{path}: a JointState has {len(msg.name)} names but '
                                     f'{len(msg.position)} positions')
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                stamps.append(stamp if stamp > 0 else bag_time)
                rows.append([msg.position[index[name]] for name in names])
    except ValueError:
        raise
    except AnyReaderError as err:
        raise ValueError(f'{path}: cannot read the bag: {err}') from None
    except Exception as err:  # noqa: B902 - storage back ends (apsw, zstd, ...) raise their own
        raise ValueError(f'{path}: malformed bag: {type(err).__name__}: {err}') from None
    if len(rows) < 2:
        raise ValueError(f'{path}: fewer than 2 JointState messages contain all of {names}')
    stamps = np.array(stamps, dtype=np.int64)
    times = 1e-9 * (stamps - stamps.min())  # integer ns first: float seconds since 1970 are coarse
    positions = np.array(rows, dtype=float)
    order = np.argsort(times, kind='stable')
    times, positions = times[order], positions[order]
    keep = np.concatenate([[True], np.diff(times) > 0.0])  # drop repeated stamps
    try:
        times, positions = _check_series(times[keep], positions[keep])
    except ValueError as err:
        raise ValueError(f'{path}: {err}') from None
    return times - times[0], positions


def write_joint_state_bag(path, times, positions, joint_names=BAXTER_LEFT_JOINTS,
                          storage='mcap', topic='/joint_states', start_time=1.7e9,
                          compress=True):
    """Write a recording as a rosbag2 (version 9) of sensor_msgs/JointState.

    The bag is written to a temporary folder next to ``path`` and renamed when complete, so a
    crash never leaves a half-written recording under ``path``.

    Parameters
    ----------
    path : str or Path
        Bag folder to create; must not exist.
    times : array_like, shape (N,)
        Strictly increasing sample times (s, from the start of the recording).
    positions : array_like, shape (N, len(joint_names))
        Joint positions (rad); velocities are stored as their finite differences.
    joint_names : sequence of str
    storage : {'mcap', 'sqlite3'}
    topic : str
    start_time : float
        Wall-clock time (s since the epoch) of the first sample.
    compress : bool
        For MCAP: zstd-compress the chunks (MCAP's own storage compression, which ros2 bag
        and rosbags read transparently).
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    path = Path(path)
    names = _check_names(joint_names)
    times, positions = _check_series(times, positions)
    if positions.shape[1] != len(names):
        raise ValueError(f'positions have {positions.shape[1]} columns, '
                         f'joint_names {len(names)}')
    plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise ValueError(f'storage must be one of {sorted(plugins)}, got {storage!r}')
    if path.exists():
        raise ValueError(f'{path} exists already; not overwriting a recording')
    ts = _typestore()
    joint_state = ts.types[JOINT_STATE_TYPE]
    header = ts.types['std_msgs/msg/Header']
    stamp_type = ts.types['builtin_interfaces/msg/Time']
    velocities = np.gradient(positions, times, axis=0)
    stamps_ns = (int(round(start_time * 1e9)) +
                 np.round((times - times[0]) * 1e9).astype(np.int64))
    # the storage file is named after the folder, so the temporary folder has the final name
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix='.' + path.name + '.')) / path.name
    try:
        writer = Writer(tmp, version=9, storage_plugin=plugins[storage])
        if compress and storage == 'mcap':
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            connection = writer.add_connection(topic, JOINT_STATE_TYPE, typestore=ts)
            for stamp, q, qd in zip(stamps_ns, positions, velocities):
                msg = joint_state(
                    header=header(stamp=stamp_type(sec=int(stamp // 10**9),
                                                   nanosec=int(stamp % 10**9)), frame_id=''),
                    name=list(names), position=q.copy(), velocity=qd.copy(),
                    effort=np.zeros(0))
                writer.write(connection, int(stamp), ts.serialize_cdr(msg, JOINT_STATE_TYPE))
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp.parent, ignore_errors=True)


# ---------------------------------------------------------------------- whole data sets
def _recordings_under(path):
    """Yield every rosbag2 recording and CSV file at or below ``path``, sorted by name."""
    if is_rosbag2(path):
        yield path
    elif path.is_file():
        if path.suffix.lower() != '.csv':
            raise ValueError(f'{path}: not a .csv file or rosbag2 recording')
        yield path
    elif path.is_dir():
        for child in sorted(path.iterdir()):
            if child.name.startswith('.'):
                continue
            if child.is_dir() or child.suffix.lower() in ('.csv', '.mcap', '.db3'):
                yield from _recordings_under(child)
    else:
        raise ValueError(f'demonstration path not found: {path}')


def load_recording(path, joint_names=BAXTER_LEFT_JOINTS):
    """Read one recording (CSV file or rosbag2) as ``(times, positions)``."""
    path = Path(path)
    if is_rosbag2(path):
        return load_joint_state_bag(path, joint_names)
    return load_baxter_csv(path, joint_names)


def load_recordings(paths=None, joint_names=BAXTER_LEFT_JOINTS):
    """Read every recording found under ``paths``, untrimmed.

    Parameters
    ----------
    paths : str or Path or sequence of them, optional
        rosbag2 folders, CSV files, or folders holding any number of either (searched
        recursively). Default :func:`default_demonstrations_dir`.
    joint_names : sequence of str
        Joints to read, in column order.

    Returns
    -------
    list of (Path, ndarray (N_i,), ndarray (N_i, len(joint_names)))
        Each recording's path, times (s) and positions (rad), sorted by path.
    """
    if paths is None:
        paths = [default_demonstrations_dir()]
    elif isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = list(paths)
    for p in paths:
        if not isinstance(p, (str, os.PathLike)) or not str(p):
            raise ValueError(f'demonstration paths must be files or folders, got {p!r}')
    recordings = [r for p in paths for r in _recordings_under(Path(p))]
    if not recordings:
        raise ValueError(f'no demonstrations (.csv or rosbag2) found in {list(map(str, paths))}')
    return [(recording,) + tuple(load_recording(recording, joint_names))
            for recording in recordings]


def trim_all(recordings, speed_threshold=None, smoothing=0.1,
             speed_fraction=REST_SPEED_FRACTION):
    """Trim the rest of each recording (:func:`trim_rest`) and resample it evenly.

    Parameters
    ----------
    recordings : sequence of (path, times, positions)
        As returned by :func:`load_recordings`.
    speed_threshold, smoothing, speed_fraction
        Passed to :func:`trim_rest`.

    Returns
    -------
    list of ndarray, each shape (T_i, d)
    """
    demos = []
    for recording, times, positions in recordings:
        try:
            times, positions = trim_rest(times, positions, speed_threshold, smoothing,
                                         speed_fraction)
        except ValueError as err:
            raise ValueError(f'{recording}: {err}') from None
        demos.append(resample(positions, times.shape[0], times))
    return demos


def load_demonstrations(paths=None, joint_names=BAXTER_LEFT_JOINTS, speed_threshold=None,
                        smoothing=0.1, speed_fraction=REST_SPEED_FRACTION):
    """Load, trim and evenly resample every demonstration found under ``paths``.

    The rest is cut at a fixed fraction of each recording's peak speed
    (:data:`REST_SPEED_FRACTION`); :func:`learn_imitation` chooses the fraction from the
    demonstrations instead.

    Parameters
    ----------
    paths : str or Path or sequence of them, optional
        rosbag2 folders, CSV files, or folders holding any number of either (searched
        recursively). Default :func:`default_demonstrations_dir`.
    joint_names : sequence of str
        Joints to read, in column order.
    speed_threshold, smoothing, speed_fraction : float
        Passed to :func:`trim_rest` (a ``speed_threshold`` in rad/s replaces the fraction).

    Returns
    -------
    list of ndarray, each shape (T_i, len(joint_names))
        The moving part of each recording, evenly spaced in time, sorted by path.
    """
    return trim_all(load_recordings(paths, joint_names), speed_threshold, smoothing,
                    speed_fraction)


def learn_imitation(paths=None, joint_names=BAXTER_LEFT_JOINTS, n_basis=10, n_steps=200,
                    speed_fractions=TRIM_FRACTIONS, smoothing=0.1, recordings=None,
                    **settings):
    """Learn the imitation from recordings, with every free setting chosen from them.

    The rest trimming (the fraction of each recording's peak speed below which it counts as
    rest) and the covariance regularisation of the ProMP are chosen together by held-out
    conditioning error: for every candidate fraction the recordings are trimmed and
    :meth:`ProMP.fit <coadapt_ros.promp.ProMP.fit>` selects the shrinkage and ridge by
    leave-one-out (k-fold beyond :data:`~coadapt_ros.promp.MAX_FOLDS` demonstrations); the
    fraction whose best median held-out joint RMSE is lowest wins (ties: the lighter trim).
    Each candidate is scored on its own trimmed demonstrations, as a user would score it, so
    the candidates stop at 20 % of the peak speed, which keeps the slow ramps (a few per cent
    of the path) rather than cutting into the movement.

    Parameters
    ----------
    paths : str or Path or sequence of them, optional
        As for :func:`load_recordings`.
    joint_names : sequence of str
    n_basis, n_steps : int
        Of the ProMP (the paper: 10 and 200).
    speed_fractions : sequence of float in (0, 1)
        Candidate trimming fractions; a single value fixes the trimming.
    smoothing : float
        Passed to :func:`trim_rest`.
    recordings : sequence of (path, times, positions), optional
        Already read recordings (:func:`load_recordings`) instead of ``paths``.
    **settings
        Further :class:`~coadapt_ros.promp.ProMP` settings (e.g. fixed ``shrinkage``).

    Returns
    -------
    ProMP
        Fitted on the demonstrations trimmed with the chosen fraction (with fewer than 3
        recordings nothing can be held out: the candidate nearest
        :data:`REST_SPEED_FRACTION` and the ProMP's fixed fallbacks); its ``selection`` holds
        the regularisation choice plus ``rest_speed_fraction``, ``cv_error_by_fraction``
        (median held-out RMSE per candidate, rad) and ``demonstrations``.
    """
    from coadapt_ros.promp import ProMP

    fractions = [float(f) for f in np.atleast_1d(speed_fractions)]
    if not fractions or any(not 0.0 < f < 1.0 for f in fractions):
        raise ValueError(f'speed_fractions must be numbers in (0, 1), got {speed_fractions!r}')
    if recordings is None:
        recordings = load_recordings(paths, joint_names)
    if len(recordings) < 3:  # nothing to hold out: the default trimming
        fractions = [min(fractions, key=lambda f: abs(f - REST_SPEED_FRACTION))]
    best, scores = None, {}
    for fraction in fractions:
        demos = trim_all(recordings, None, smoothing, fraction)
        model = ProMP(n_basis=n_basis, n_steps=n_steps, n_joints=len(joint_names),
                      **settings).fit(demos)
        score = np.inf if model.selection is None else model.selection['cv_error_median']
        scores[fraction] = score
        if best is None or score < best[0]:
            best = (score, fraction, model)
    _, fraction, model = best
    selection = dict(model.selection or {})
    selection.update(rest_speed_fraction=fraction, demonstrations=len(recordings),
                     cv_error_by_fraction={str(f): (None if not np.isfinite(v) else float(v))
                                           for f, v in scores.items()})
    model.selection = selection
    return model
