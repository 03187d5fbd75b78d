"""bag_recorder: record topics into a rosbag2 (MCAP or sqlite3) with the ``rosbags`` library.

rosbag2 itself cannot be installed here; this node writes the same format, which ``ros2 bag
info``/``ros2 bag play`` and the ``rosbags`` and ``mcap`` readers accept:

- subscribes with ``raw=True`` and writes the serialized CDR bytes untouched, stamped with the
  receive time (the node clock, so simulated time under ``use_sim_time``);
- message types come from the topic contract (:data:`coadapt_ros.nodes.qos.TOPICS`) or, for
  other topics, from the ROS graph once a publisher appears; definitions come from the rosbags
  typestore ``ROS2_JAZZY``;
- the QoS offered by the publishers is stored per topic (``offered_qos_profiles``), so latched
  topics re-latch on playback; latched publishers are read with a transient_local subscription
  so their stored sample is recorded too (rosbag2's adaptive QoS);
- the bag is closed (metadata.yaml written) when the node is destroyed: on SIGINT and SIGTERM;
- every ``flush_interval`` seconds what was received is made durable: MCAP closes the pending
  chunk and writes it to the file (fsynced on a thread of its own, so a slow disk never
  stalls receiving), sqlite3 commits. A SIGKILL or a power cut loses
  at most that window; ``coadapt-bag-reindex <bag>`` (:mod:`coadapt_ros.apps.bag_reindex`) then
  repairs the torn MCAP file and writes the missing metadata.yaml, as ``ros2 bag reindex``.
  (The flush reaches into the rosbags writers, which have no public flush.)
- its health on ``/diagnostics`` counts the messages: ``messages`` recorded in all, one value
  per topic (its name), and ``durable``, the messages made durable by the latest flush (said
  once they are: after the fsync, or the sqlite3 commit);
- a publisher of a recorded topic with another type than the one recorded is not recorded (a
  topic has one type in a bag): said once per type, in the log and on ``/diagnostics``;
- a write that fails (a full disk, an I/O error) stops the recording, not the node: one error
  naming the bag and the problem (log and ``/diagnostics``, which counts the ``dropped``
  messages after it); at shutdown the bag is closed as it is and repaired as
  ``coadapt-bag-reindex`` does, so every message flushed before the failure stays readable.
"""

from contextlib import suppress
from datetime import datetime, timezone
import errno
import os
from pathlib import Path
import sqlite3
import threading

from coadapt_ros.apps.bag_reindex import hold_recording_lock, reindex, storage_file_of
from coadapt_ros.nodes.diagnostics import Health
from coadapt_ros.nodes.parameters import declare
from coadapt_ros.nodes.qos import message_class, TOPICS
from coadapt_ros.nodes.runtime import run_node
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import get_typestore, Stores

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
IF_EXISTS = ('error', 'suffix')
#: Topics never recorded by ``all_topics`` (ROS infrastructure), as ``ros2 bag record -a``.
INFRASTRUCTURE = ('/rosout', '/parameter_events')
#: What a failing write raises: the file (MCAP) or the database (sqlite3).
WRITE_ERRORS = (OSError, sqlite3.Error)
#: rosbag2's encoding of an infinite duration in offered_qos_profiles.
_INFINITE = QosTime(2147483647, 4294967295)
_INFINITE_NS = 2**63 - 1


def default_bag_name(now=None):
    """Return ``rosbag2_YYYY_MM_DD-HH_MM_SS`` (UTC), the name ``ros2 bag record`` would use."""
    now = now or datetime.now(timezone.utc)
    return now.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def bag_path(output, if_exists='error', now=None):
    """Return the folder to write the bag to, refusing or suffixing an existing one.

    Parameters
    ----------
    output : str
        Wanted folder ('' for :func:`default_bag_name` in the current directory).
    if_exists : {'error', 'suffix'}
        What to do if it exists: raise FileExistsError, or append a UTC timestamp (and a
        counter if that exists too).
    """
    if if_exists not in IF_EXISTS:
        raise ValueError(f'if_exists must be one of {IF_EXISTS}, got {if_exists!r}')
    path = Path(output or default_bag_name(now)).expanduser()
    if not path.exists():
        return path
    if if_exists == 'error':
        raise FileExistsError(f'{path} exists already; a bag is never overwritten: choose '
                              'another output or set if_exists:=suffix')
    stamp = (now or datetime.now(timezone.utc)).strftime('%Y%m%d-%H%M%S')
    candidate = path.with_name(f'{path.name}_{stamp}')
    counter = 1
    while candidate.exists():
        candidate = path.with_name(f'{path.name}_{stamp}_{counter}')
        counter += 1
    return candidate


def _qos_time(duration):
    """Return an rclpy Duration as a rosbags QosTime (rosbag2's encoding of infinity)."""
    nanoseconds = duration.nanoseconds
    if nanoseconds >= _INFINITE_NS or nanoseconds < 0:
        return _INFINITE
    return QosTime(nanoseconds // 1_000_000_000, nanoseconds % 1_000_000_000)


def rosbags_qos(profile):
    """Return the rosbags ``Qos`` of an rclpy QoSProfile (for ``offered_qos_profiles``)."""
    return Qos(
        history=QosHistory(int(profile.history)), depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def subscription_qos(offered, fallback=None, depth=100):
    """Return a subscription QoS that matches every offered profile (rosbag2's adaptive QoS).

    Reliable only if every publisher is reliable (a reliable reader cannot match a
    best-effort writer); transient_local only if every publisher is, so latched samples are
    received. Without publishers the ``fallback`` (the contract QoS) decides.
    """
    profiles = list(offered) or ([fallback] if fallback is not None else [])
    reliable = bool(profiles) and all(
        p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = bool(profiles) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


class _Syncer:
    """fsyncs a file descriptor on a thread of its own, so a slow disk never stalls receiving.

    The executor thread keeps writing (POSIX allows write and fsync at once); a request made
    while a sync runs is served by the next one. Each sync that succeeds calls
    ``on_synced(count)`` (on this thread) with the count its request came with; one that fails
    calls ``on_failed(error)``: data said durable only once it is.
    """

    def __init__(self, on_synced=None, on_failed=None):
        self._wake = threading.Condition()
        self._fd = None
        self._count = None
        self._stopping = False
        self._on_synced = on_synced or (lambda count: None)
        self._on_failed = on_failed or (lambda error: None)
        self.syncs = 0
        self._thread = threading.Thread(target=self._loop, name='bag-fsync', daemon=True)
        self._thread.start()

    def request(self, fd, count=None):
        """Ask for an fsync of ``fd`` (an int) soon; ``count``: what it makes durable."""
        with self._wake:
            self._fd, self._count = fd, count
            self._wake.notify()

    def stop(self):
        """Finish the pending sync and end the thread (safe to call twice)."""
        with self._wake:
            self._stopping = True
            self._wake.notify()
        self._thread.join(timeout=10.0)

    def _loop(self):
        while True:
            with self._wake:
                while self._fd is None and not self._stopping:
                    self._wake.wait()
                fd, self._fd = self._fd, None
                count = self._count
                if fd is None:
                    return
            try:
                os.fsync(fd)
            except OSError as error:
                if error.errno != errno.EBADF:  # EBADF: closed meanwhile, by close()
                    self._on_failed(error)
                continue
            self.syncs += 1
            self._on_synced(count)


class BagRecorder(Node):
    """Record topics into a rosbag2 until the node is destroyed.

    Parameters
    ----------
    **kwargs
        Passed to ``rclpy.node.Node`` (e.g. ``context``, ``parameter_overrides``).
    """

    def __init__(self, **kwargs):
        super().__init__('bag_recorder', **kwargs)
        self.health = Health(self)
        self._declare_parameters()
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        for topic in self.topics:  # before the bag exists: a bad name leaves no empty bag
            self._resolved(topic)
        try:
            self.writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
            self.writer.open()
        except WriterError as exc:  # e.g. another recorder made the folder meanwhile
            raise FileExistsError(f'cannot create the bag {self.path}: {exc}') from None
        # marks the bag as being recorded: coadapt-bag-reindex refuses it until we are done
        self._lock = hold_recording_lock(storage_file_of(self.path))
        self.connections = {}
        self.counts = {}
        self.subscriptions_by_topic = {}
        self._waiting = {}  # resolved topic -> contract QoS (or None) until its type is known
        self._failed = set()
        self._other_types = set()  # (topic, type) of publishers a topic's type shuts out
        self.failure = None  # why writing failed (the recording stopped), None while it works
        # failure and the health level change together (the fsync thread reports too)
        self._state_lock = threading.Lock()
        self._warnings = []  # topics or types not recorded: the level stays WARN while recording
        self.dropped = 0     # messages received after that
        self.health.ready(f'recording to {self.path}', storage=self.storage)
        for topic in self.topics:
            self._request(topic)
        self.create_timer(self.discovery_period, self._discover)
        self.flushes = 0
        self._syncer = _Syncer(self._synced, self._write_failed)
        self.create_timer(self.flush_interval, self.flush)
        self._discover()
        if self._waiting:
            self.get_logger().info(f'waiting for a publisher to learn the type of: '
                                   f'{sorted(self._waiting)}')
        self.get_logger().info(f'recording {len(self.topics)} topic(s)'
                               f'{" and all others" if self.all_topics else ""} to '
                               f'{self.path} ({self.storage})')

    def _declare_parameters(self):
        """Declare every parameter (defaults as in config/bag_recorder.yaml)."""
        output = declare(self, 'output', '', 'Bag folder to create (empty: '
                         'rosbag2_YYYY_MM_DD-HH_MM_SS in the current directory).',
                         read_only=True)
        self.storage = declare(self, 'storage', 'mcap', 'Storage plugin: mcap or sqlite3.',
                               read_only=True, constraints='mcap or sqlite3')
        if self.storage not in STORAGES:
            raise ValueError(f'storage must be one of {sorted(STORAGES)}, got '
                             f'{self.storage!r}')
        if_exists = declare(self, 'if_exists', 'error', 'If the bag folder exists: error '
                            '(refuse) or suffix (append a timestamp).', read_only=True,
                            constraints='error or suffix')
        self.topics = declare(self, 'topics', sorted(TOPICS), 'Topics to record (relative '
                              'names resolve in the node namespace).', read_only=True)
        self.all_topics = declare(self, 'all_topics', False, 'Also record every other topic '
                                  'that appears (except /rosout and /parameter_events).',
                                  read_only=True)
        self.discovery_period = declare(self, 'discovery_period', 0.5, 'Seconds between '
                                        'looks for the types of not yet seen topics.',
                                        value_range=(0.05, 10.0), read_only=True)
        self.depth = declare(self, 'queue_depth', 100, 'Subscription queue depth.',
                             value_range=(1, 10000), read_only=True)
        self.flush_interval = declare(self, 'flush_interval', 1.0, 'Seconds between flushes '
                                      'to disk (MCAP chunk written and fsynced, sqlite3 '
                                      'commit): what a crash can lose at most.',
                                      value_range=(0.05, 60.0), read_only=True)
        self.path = bag_path(output, if_exists)

    # ---------------------------------------------------------------- subscriptions

    def _resolved(self, topic):
        """Return ``topic`` resolved in the node's namespace, or raise ValueError naming it."""
        try:
            return self.resolve_topic_name(topic)
        except RuntimeError as exc:  # rclpy's RCLError
            raise ValueError(f'topics: {topic!r} is not a valid topic name ({exc})') from None

    def _request(self, topic):
        """Subscribe to ``topic`` now if its type is known, or when a publisher shows it."""
        resolved = self._resolved(topic)
        if resolved in self.subscriptions_by_topic or resolved in self._waiting:
            return  # listed twice (e.g. 'x' and '/x')
        contract = TOPICS.get(topic.lstrip('/'))
        if contract is not None:
            self._subscribe(resolved, contract[0], contract[1])
        else:
            self._waiting[resolved] = None

    def _discover(self):
        """Look up the types of waiting topics (and, with all_topics, new ones)."""
        graph = dict(self.get_topic_names_and_types())
        if self.all_topics:
            for name in graph:
                if (name not in self.subscriptions_by_topic and name not in INFRASTRUCTURE
                        and name not in self._failed):
                    self._waiting.setdefault(name, None)
        for name in list(self.subscriptions_by_topic):
            self._adapt(name)
            self._check_type(name, graph.get(name, []))
        for name in list(self._waiting):
            types = graph.get(name)
            if not types:
                continue
            del self._waiting[name]
            if len(types) > 1:
                self._fail(name, f'it has several types {types}')
                continue
            self._subscribe(name, types[0], None)

    def _check_type(self, topic, types):
        """Say once per type that a publisher of ``topic`` with another type is not recorded.

        A topic has one type in a bag (and a subscription one type); rosbag2 too records the
        first it sees.
        """
        recorded = self.subscriptions_by_topic[topic][2]
        for other in types:
            if other == recorded or (topic, other) in self._other_types:
                continue
            self._other_types.add((topic, other))
            reason = (f'not recording {topic} as {other}: a publisher offers that type, and '
                      f'the bag records {topic} as {recorded}')
            self.get_logger().error(reason)
            self._warn(reason)

    def _fail(self, topic, reason):
        """Log once that ``topic`` cannot be recorded."""
        self._failed.add(topic)
        self.get_logger().error(f'not recording {topic}: {reason}')
        self._warn(f'not recording {topic}: {reason}')

    def _warn(self, reason):
        """Keep ``reason`` on /diagnostics (WARN) for as long as the recording runs."""
        with self._state_lock:
            self._warnings.append(reason)
            if self.failure is None:
                self.health.warn(reason)

    def _recording(self, **values):
        """Say the recording works (OK, or WARN with what is not recorded); caller locks."""
        if self._warnings:
            self.health.warn(f'recording to {self.path}; ' + '; '.join(self._warnings),
                             **values)
        else:
            self.health.ok(f'recording to {self.path}', **values)

    def _subscribe(self, topic, type_name, contract_qos):
        """Create the raw subscription of ``topic`` with a QoS matching its publishers."""
        if type_name not in self.typestore.fielddefs:
            self._fail(topic, f'type {type_name} is not in the ROS2_JAZZY typestore')
            return
        try:
            msg_type = message_class(type_name)
        except ValueError as exc:
            self._fail(topic, str(exc))
            return
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
        qos = subscription_qos(offered, contract_qos, self.depth)
        subscription = self.create_subscription(
            msg_type, topic, lambda data, t=topic, n=type_name, c=contract_qos:
            self._record(t, n, c, data), qos, raw=True)
        self.subscriptions_by_topic[topic] = (subscription, msg_type, type_name, contract_qos,
                                              qos)

    def _adapt(self, topic):
        """Re-subscribe with a weaker QoS if a publisher appeared that the current one misses.

        A reliable reader does not match a best-effort writer, and a transient_local reader
        does not match a volatile writer: downgrade then, as rosbag2 does.
        """
        subscription, msg_type, type_name, contract_qos, qos = self.subscriptions_by_topic[topic]
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
        if not offered:
            return
        wanted = subscription_qos(offered, None, self.depth)
        weaker_reliability = (qos.reliability == ReliabilityPolicy.RELIABLE
                              and wanted.reliability != ReliabilityPolicy.RELIABLE)
        weaker_durability = (qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
                             and wanted.durability != DurabilityPolicy.TRANSIENT_LOCAL)
        if not (weaker_reliability or weaker_durability):
            return
        self.destroy_subscription(subscription)
        self.get_logger().info(f'{topic}: a publisher offers a weaker QoS; re-subscribing '
                               f'({wanted.reliability.name}, {wanted.durability.name})')
        new = self.create_subscription(
            msg_type, topic, lambda data, t=topic, n=type_name, c=contract_qos:
            self._record(t, n, c, data), wanted, raw=True)
        self.subscriptions_by_topic[topic] = (new, msg_type, type_name, contract_qos, wanted)

    # ---------------------------------------------------------------- writing

    def _connection(self, topic, type_name, contract_qos):
        """Return the bag connection of ``topic``, created with the offered QoS on first use."""
        connection = self.connections.get(topic)
        if connection is None:
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
            if not offered and contract_qos is not None:
                offered = [contract_qos]
            connection = self.writer.add_connection(
                topic, type_name, typestore=self.typestore,
                offered_qos_profiles=[rosbags_qos(profile) for profile in offered])
            self.connections[topic] = connection
            self.counts[topic] = 0
        return connection

    def _record(self, topic, type_name, contract_qos, data):
        """Write one serialized message, stamped with the receive time."""
        if self.writer is None:
            return
        if self.failure is not None:
            self.dropped += 1
            self.health.error(f'recording stopped: {self.failure}', dropped=self.dropped)
            return
        stamp = self.get_clock().now().nanoseconds
        try:
            self.writer.write(self._connection(topic, type_name, contract_qos), stamp, data)
        except WRITE_ERRORS as exc:
            self._write_failed(exc)
            return
        self.counts[topic] += 1
        # on /diagnostics: messages recorded in all and per topic
        with self._state_lock:
            if self.failure is None:
                self._recording(messages=sum(self.counts.values()),
                                **{topic: self.counts[topic]})

    def flush(self):
        """Make every message written so far durable (a crash then loses nothing before it).

        Returns
        -------
        bool
            True if something was flushed.
        """
        storage = getattr(self.writer, 'storage', None)
        if storage is None or self.failure is not None:
            return False
        try:
            return self._flush(storage)
        except WRITE_ERRORS as exc:
            self._write_failed(exc)
            return False

    def _flush(self, storage):
        """Flush the rosbags storage writer ``storage`` (:meth:`flush`); return whether done."""
        chunk = getattr(storage, 'chunk', None)
        if chunk is not None:  # rosbags' McapWriter: close the pending chunk into the file
            if not chunk.bio.tell():
                return False
            storage.close_chunk()
            storage.bio.flush()  # in the OS now: a killed process loses nothing before this
            # on disk soon, off this thread; said durable (_synced) once it is
            self._syncer.request(storage.bio.fileno(), sum(self.counts.values()))
        elif getattr(storage, 'conn', None) is not None:  # Sqlite3Writer
            if not storage.conn.in_transaction:
                return False
            storage.conn.commit()
            self._synced(sum(self.counts.values()))
        else:
            return False
        self.flushes += 1
        return True

    def _synced(self, count):
        """Say ``count`` messages are durable (from the fsync thread too)."""
        with self._state_lock:   # not over a failure the executor thread just reported
            if self.failure is None:
                self._recording(durable=count)

    def _write_failed(self, exc):
        """Stop the recording after a failed write or fsync (that thread too): say so once."""
        with self._state_lock:
            if self.failure is not None:
                return   # stopped already (a write and an fsync may both fail)
            self.failure = f'writing {self.path} failed: {exc}'
            self.health.error(f'recording stopped: {self.failure}', dropped=self.dropped)
        self.get_logger().error(
            f'recording stopped: {self.failure}. What was flushed before is kept: the bag is '
            'closed as it is and repaired at shutdown (else run coadapt-bag-reindex '
            f'{self.path})')

    def close(self):
        """Close the bag (writes metadata.yaml); safe to call twice.

        After a failed write (or a failed close) the storage file is closed as it is and
        repaired like ``coadapt-bag-reindex`` does: what was flushed before stays readable.
        """
        writer, self.writer = self.writer, None
        self._syncer.stop()
        if writer is None:
            return
        try:
            self._close(writer)
        finally:
            self._release_lock()

    def _release_lock(self):
        """Drop the lock marking the bag as being recorded (safe to call twice)."""
        lock, self._lock = self._lock, None
        if lock is not None:
            os.close(lock)

    def _close(self, writer):
        """Close ``writer`` (:meth:`close`), or, if it failed, abort it and repair the bag."""
        if self.failure is None:
            try:
                writer.close()
            except (WriterError, *WRITE_ERRORS) as exc:
                self.failure = f'closing {self.path} failed: {exc}'
                self.get_logger().error(self.failure)
            else:
                total = sum(self.counts.values())
                self.get_logger().info(f'closed {self.path}: {total} message(s) on '
                                       f'{len(self.counts)} topic(s)')
                return
        with suppress(Exception):  # the file may refuse its last buffered bytes too
            writer.abort()
        self._release_lock()  # reindex takes it itself
        try:
            summary = reindex(self.path)
        except Exception as exc:  # noqa: B902 - whatever it is, the bag stays for a later try
            self.get_logger().error(f'{self.path} is left as it is ({exc}): run '
                                    f'coadapt-bag-reindex {self.path} once the disk is fixed')
            return
        self.get_logger().warning(
            f'closed {self.path} after the failure and repaired it: '
            f'{summary["message_count"]} message(s) kept, {self.dropped} dropped after the '
            'failure')

    def destroy_node(self):
        """Close the bag, then destroy the node."""
        self.close()
        return super().destroy_node()


def main(args=None):
    """Run bag_recorder (``bag_recorder --ros-args -p output:=my_bag``)."""
    return run_node(BagRecorder, args)
