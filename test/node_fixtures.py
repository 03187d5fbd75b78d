"""Shared helpers of the node tests: a small synthetic demonstration set, scenes, messages.

The shipped demonstrations are the imitation node's default; the node tests learn from a few
synthetic CSV recordings instead, so they neither wait for the full set nor depend on it.
"""

import json
import threading
import time

import numpy as np
import yaml

from coadapt_ros.demonstrations import write_baxter_csv
from coadapt_ros.kinematics import BAXTER_LEFT_JOINTS
from coadapt_ros.nodes import conversions
from coadapt_ros.util.resources import share_path
from coadapt_ros.scene import load_scenario, Obstacle

JOINTS = BAXTER_LEFT_JOINTS


def scenario():
    """Return the leaking-bottle scenario: scene, start (7,), goal (7,)."""
    return load_scenario('leaking_bottle_bowl')


def _min_jerk(s):
    return 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5


def synthetic_demo(start, goal, rng, rate=100.0, duration=4.0, rest=0.5):
    """Return times (N,) and positions (N, 7) of one demo: rest, a lifted transfer, rest."""
    n_move = int(duration * rate)
    s = _min_jerk(np.linspace(0.0, 1.0, n_move))[:, None]
    lift = np.sin(np.pi * s) * (np.array([0.0, -0.15, 0.0, 0.2, 0.0, 0.0, 0.0])
                                * rng.uniform(0.7, 1.3))
    move = start + (goal - start) * s + lift
    n_rest = int(rest * rate)
    positions = np.vstack([np.repeat(move[:1], n_rest, 0), move, np.repeat(move[-1:], n_rest, 0)])
    times = np.arange(len(positions)) / rate
    return times, positions


def write_demos(folder, count=6, seed=0):
    """Write ``count`` synthetic Baxter CSV demonstrations into ``folder``; return it."""
    _, start, goal = scenario()
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        jitter = rng.normal(0.0, 0.03, size=(2, 7))
        times, positions = synthetic_demo(start + jitter[0], goal + jitter[1], rng)
        write_baxter_csv(folder / f'demo_{i:02d}.csv', times, positions)
    return folder


def request(start, goal):
    """Return a ``task/request`` message."""
    return conversions.task_request_msg(start, goal, JOINTS)


def obstacles_msg(obstacles):
    """Return a MarkerArray that replaces the scene with ``obstacles``."""
    return conversions.obstacle_markers(obstacles)


def obstacle_at(point, radius=0.05, kind='bowl'):
    """Return an Obstacle centred at ``point``."""
    return Obstacle(center=np.asarray(point, float), radius=radius, kind=kind)


def status(msg):
    """Return the JSON object of a std_msgs/String status message."""
    return json.loads(msg.data)


def statuses(collected):
    """Return every JSON status a Inbox holds."""
    return [status(m) for m in collected.messages]


def positions_of(msg):
    """Return times (T,) and positions (T, 7) of a JointTrajectory (columns in JOINTS order)."""
    return conversions.trajectory_from_msg(msg, JOINTS, increasing_time=False)


def health_value(diagnostics, node_name, key):
    """Return a value of a node's latest health on ``/diagnostics`` (str; None if not yet).

    ``diagnostics`` is a Inbox of DiagnosticArray messages.
    """
    for array in reversed(diagnostics.messages):
        for status in array.status:
            if status.name == f'{node_name}: health':
                values = {kv.key: kv.value for kv in status.values}
                if key in values:
                    return values[key]
    return None


def health_count(diagnostics, node_name, key):
    """Return a count a node reports on ``/diagnostics`` (0 until it reports one)."""
    value = health_value(diagnostics, node_name, key)
    return 0 if value is None else int(value)


class BackgroundSpin:
    """Spin a harness' executor on a thread (so the test thread can publish at a fixed rate)."""

    def __init__(self, harness):
        self._harness = harness
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self):
        while not self._stop.is_set():
            self._harness.executor.spin_once(timeout_sec=0.01)

    def __enter__(self):
        """Start spinning."""
        self._thread.start()
        return self

    def __exit__(self, *exc):
        """Stop spinning and join the thread."""
        self._stop.set()
        self._thread.join(timeout=5.0)


class Gate:
    """A callable that holds every call of ``inner`` until the test opens it.

    Put in place of a node's work function, it makes "while the node is busy" an event:
    :attr:`entered` is set once a call waits, and the call goes on after :meth:`open`.

    Parameters
    ----------
    inner : callable
    timeout : float
        Longest a call waits (s) before it raises TimeoutError.
    """

    def __init__(self, inner, timeout=120.0):
        self.inner = inner
        self.timeout = timeout
        self.entered = threading.Event()
        self._open = threading.Event()

    def __call__(self, *args, **kwargs):
        """Say a call is waiting, wait until open, then call ``inner``."""
        self.entered.set()
        if not self._open.wait(self.timeout):
            raise TimeoutError(f'the gate stayed closed for {self.timeout} s')
        return self.inner(*args, **kwargs)

    def open(self):
        """Let the waiting call and every later one through."""
        self._open.set()


def publish_at_rate(publisher, messages, rate=1000.0):
    """Publish ``messages`` at ``rate`` Hz (best effort pacing); return the achieved rate."""
    began = time.monotonic()
    for i, msg in enumerate(messages):
        publisher.publish(msg)
        delay = began + (i + 1) / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return len(messages) / max(time.monotonic() - began, 1e-9)


def publish_in_batches(ros, publisher, messages, node, batch=5):
    """Publish ``messages`` a few at a time, each batch once the in-process ``node`` took the last.

    A reliable reader keeps only the newest ``depth`` messages it has not taken, so a stream at
    a fixed rate loses some when the node falls behind (on a busy machine); batches smaller
    than the depth arrive whole, however slow the machine (see ``RosHarness.drain``).
    """
    assert ros.wait_for_subscribers(publisher, timeout=30.0)
    for begin in range(0, len(messages), batch):
        for msg in messages[begin:begin + batch]:
            publisher.publish(msg)
        ros.wait_delivered(publisher)
        ros.drain(node)


#: Parameters every rclpy node declares by itself.
_BUILTIN_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def declared_parameters(node):
    """Return a node's own parameters as plain Python values (arrays as lists)."""
    values = {}
    for name in node.list_parameters([], 0).names:
        if name in _BUILTIN_PARAMETERS:
            continue
        value = node.get_parameter(name).value
        values[name] = value if isinstance(value, (str, bool, int, float)) else list(value)
    return values


def config_parameters(filename):
    """Return the ``/**: ros__parameters`` mapping of a shipped config file."""
    return yaml.safe_load(share_path('config', filename).read_text())['/**']['ros__parameters']
