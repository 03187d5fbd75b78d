"""The ROS side of ``make demo``: every node as its own process and a scripted user as a client.

:class:`NodeGroup` starts the console-script entry points (``bag_recorder`` first, so the bag
holds everything, then ``sim_node``, ``imitation_node``, ``adaptation_node``,
``feedback_node``, ``learning_node``) with ``--ros-args --params-file``, each with its own log
file, in its own session and with a parent-death signal, so no node outlives the demo; they
are stopped with SIGINT (then SIGTERM, then SIGKILL) in reverse order.

:class:`LoopClient` is the scripted user's ROS endpoint, an in-process rclpy node on a private
context: it publishes the scene (``scene/obstacles``), the context (``task/context``) and
requests (``task/request``), forwards a trajectory to ``arm/joint_trajectory``, publishes
``feedback/trajectory``, calls ``adaptation/adapt`` and ``sim/snapshot``, and waits, always with
a timeout, for what the nodes answer. A wait that fails raises :class:`DemoError` naming the
node, what it said and the end of its log.

The environment of the demo and its children (:func:`ros_environment`): DDS discovery on
loopback only (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and ``ROS_DOMAIN_ID`` from the
environment, or :data:`DEFAULT_DOMAIN_ID`.
"""

import ctypes
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray
import yaml

from coadapt_ros.kinematics import BAXTER_LEFT_JOINTS
from coadapt_ros.nodes import conversions
from coadapt_ros.nodes.qos import topic_qos
from coadapt_ros.simulated_user import clearance, COLLISION_TOLERANCE, follows_manner

#: ROS_DOMAIN_ID of the demo when the environment names none (the Makefile's default too).
DEFAULT_DOMAIN_ID = 37
#: Start order; stopped in reverse, so the recorder closes the bag last.
NODE_ORDER = ('bag_recorder', 'sim_node', 'imitation_node', 'adaptation_node',
              'feedback_node', 'learning_node')
JOINTS = list(BAXTER_LEFT_JOINTS)
#: Topics the scripted user listens to.
LISTENED = {
    'imitation/trajectory': JointTrajectory, 'imitation/std': JointTrajectory,
    'imitation/status': String, 'adaptation/trajectory': JointTrajectory,
    'adaptation/status': String, 'feedback/status': String, 'learning/status': String,
    'learning/error': Float64, 'reward/weights': String, 'sim/execution': String,
    'sim/status': String, 'joint_states': JointState,
}
#: Topics the scripted user publishes, with the nodes that must read them before it does.
PUBLISHED = {
    'scene/obstacles': (MarkerArray, ('sim_node', 'imitation_node', 'adaptation_node',
                                      'learning_node', 'bag_recorder')),
    'task/context': (String, ('adaptation_node', 'learning_node', 'bag_recorder')),
    'task/request': (JointTrajectory, ('imitation_node', 'bag_recorder')),
    'feedback/trajectory': (JointTrajectory, ('feedback_node', 'bag_recorder')),
    'arm/joint_trajectory': (JointTrajectory, ('sim_node', 'bag_recorder')),
    'sim/set_joints': (JointState, ('sim_node',)),
}
#: Endpoints that show a node is up (its heavy start-up work is done before they exist).
READY_ENDPOINTS = {
    'sim_node': ('service', 'sim/snapshot'),
    'imitation_node': ('subscription', 'task/request'),
    'adaptation_node': ('service', 'adaptation/adapt'),
    'feedback_node': ('service', 'feedback/stop'),
    'learning_node': ('service', 'learning/reset'),
    'bag_recorder': ('subscription', 'feedback/trajectory'),
}


class DemoError(RuntimeError):
    """A stage of the demo failed; the message says which node and what it reported."""


def ros_environment(environ=None, default_domain=DEFAULT_DOMAIN_ID):
    """Return the environment of the demo and its nodes: loopback DDS and a ROS_DOMAIN_ID.

    Parameters
    ----------
    environ : mapping, optional
        Base environment (``os.environ`` when None); not modified.
    default_domain : int
        ROS_DOMAIN_ID used when ``environ`` has none (or an empty one).

    Returns
    -------
    dict
        A copy with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``ROS_DOMAIN_ID`` and
        unbuffered Python output (the node logs are read while they run).
    """
    env = dict(os.environ if environ is None else environ)
    domain = env.get('ROS_DOMAIN_ID', '').strip() or str(default_domain)
    if not domain.isdigit() or not 0 <= int(domain) <= 232:
        raise ValueError(f'ROS_DOMAIN_ID must be an integer in 0..232, got {domain!r}')
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=domain,
               PYTHONUNBUFFERED='1')
    env.setdefault('MPLBACKEND', 'Agg')
    return env


def _executable_candidates(name):
    """Yield the places a console-script entry point may be, most specific first."""
    package = Path(__file__).resolve().parents[1]  # .../coadapt_ros
    if package.parent.name == 'site-packages':     # <prefix>/lib/pythonX.Y/site-packages
        yield package.parents[3] / 'lib' / 'coadapt_ros' / name   # this colcon install
    try:  # a sourced colcon workspace: where `ros2 run coadapt_ros <name>` looks
        from ament_index_python.packages import get_package_prefix
        yield Path(get_package_prefix('coadapt_ros')) / 'lib' / 'coadapt_ros' / name
    except Exception:  # noqa: B902 - not indexed (pip or a source checkout)
        pass
    yield Path(sys.executable).parent / name      # a venv or pip install
    found = shutil.which(name)
    if found is not None:
        yield Path(found)


def executable(name):
    """Return the path of a console-script entry point of this package.

    Looked for in ``lib/coadapt_ros`` of the colcon install this module runs from, then of the
    ``coadapt_ros`` prefix in the ament index (a sourced workspace, as ``ros2 run``), then next
    to this Python (a venv or pip install), then on PATH.

    Raises
    ------
    DemoError
        If none of them has it.
    """
    for candidate in _executable_candidates(name):
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    raise DemoError(f'entry point {name!r} not found in lib/coadapt_ros of a colcon install '
                    f'(source its setup.sh), next to {sys.executable} nor on PATH '
                    '(pip install -e . creates it)')


def write_params_file(path, params):
    """Write a ``--params-file`` YAML (``/**: ros__parameters: ...``); return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': dict(params)}},
                                   default_flow_style=False, sort_keys=True))
    return path


def _die_with_parent():
    """Ask Linux to SIGTERM this child when the demo dies, even by SIGKILL (no orphans)."""
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the demo's finally-block still stops it
        pass


class NodeProcess:
    """One node entry point run as a child process with its log in a file.

    Parameters
    ----------
    name : str
        Entry point, e.g. ``'sim_node'``.
    params_file : path
        Passed as ``--ros-args --params-file``.
    log_path : path
        stdout and stderr of the process.
    env : dict
        Its environment (see :func:`ros_environment`).
    """

    def __init__(self, name, params_file, log_path, env):
        self.name = name
        self.argv = [executable(name), '--ros-args', '--params-file', str(params_file)]
        self.log_path = Path(log_path)
        self.env = env
        self.process = None
        self._log = None

    def start(self):
        """Start the process (own session, dies with the demo); return self."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, 'wb')
        self.process = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, env=self.env,
                                        start_new_session=True, preexec_fn=_die_with_parent)
        return self

    @property
    def alive(self):
        """Return whether the process is running."""
        return self.process is not None and self.process.poll() is None

    def tail(self, lines=12):
        """Return the last ``lines`` lines of the log."""
        try:
            text = self.log_path.read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])

    def stop(self, timeout=10.0):
        """Stop with SIGINT (SIGTERM, then SIGKILL if it hangs); return the exit status."""
        if self.process is None:
            return None
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            if self.process.poll() is not None:
                break
            try:
                self.process.send_signal(sig)
                self.process.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
            except ProcessLookupError:
                break
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.process.poll()


class NodeGroup:
    """The demo's node processes: started in :data:`NODE_ORDER`, stopped in reverse.

    Parameters
    ----------
    params : dict
        Node name -> parameter dict (written to ``<folder>/params/<node>.yaml``).
    folder : path
        Output folder; logs go to ``<folder>/logs/<node>.log``.
    env : dict
        Environment of every child.
    """

    def __init__(self, params, folder, env):
        folder = Path(folder)
        self.nodes = {}
        for name in NODE_ORDER:
            params_file = write_params_file(folder / 'params' / f'{name}.yaml',
                                            params.get(name, {}))
            self.nodes[name] = NodeProcess(name, params_file, folder / 'logs' / f'{name}.log',
                                           env)
        self.statuses = {}

    def start(self):
        """Start every node; return self."""
        for node in self.nodes.values():
            node.start()
        return self

    def check_alive(self):
        """Raise DemoError if a node has exited, with the end of its log."""
        for name, node in self.nodes.items():
            if node.process is not None and not node.alive:
                raise DemoError(f'{name} exited with status {node.process.returncode}; the end '
                                f'of {node.log_path}:\n{node.tail()}')

    def tail(self, name, lines=12):
        """Return the end of a node's log ('' for an unknown node)."""
        node = self.nodes.get(name)
        return node.tail(lines) if node is not None else ''

    def stop(self):
        """Stop every node (SIGINT), the recorder last; return name -> exit status."""
        for name in reversed(list(self.nodes)):
            self.statuses[name] = self.nodes[name].stop()
        return self.statuses

    def __enter__(self):
        """Start the nodes."""
        return self.start()

    def __exit__(self, *exc):
        """Stop the nodes, whatever happened."""
        self.stop()


class Inbox:
    """Messages received on one topic, in order."""

    def __init__(self):
        self.messages = []

    def __call__(self, msg):
        """Store a message."""
        self.messages.append(msg)

    def mark(self):
        """Return how many messages have arrived (to wait for later ones)."""
        return len(self.messages)

    def since(self, mark):
        """Return the messages that arrived after ``mark``."""
        return self.messages[mark:]

    @property
    def last(self):
        """Return the latest message or None."""
        return self.messages[-1] if self.messages else None


def _json(msg):
    """Return the JSON object of a String message ({} when it is not one)."""
    try:
        return conversions.json_from_msg(msg)
    except ValueError:
        return {}


class LoopClient:
    """The scripted user's ROS endpoint (an in-process node on a private context).

    Parameters
    ----------
    group : NodeGroup
        The node processes (checked while waiting; their logs explain failures).
    execution_timeout : float
        Longest wait (s) for one simulated execution beyond its nominal duration.
    """

    def __init__(self, group, execution_timeout=30.0):
        self.group = group
        self.execution_timeout = execution_timeout
        self.context = Context()
        # No rclpy signal handlers: Ctrl-C stays a KeyboardInterrupt that stops the nodes.
        rclpy.init(context=self.context, args=[],
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node('demo_user', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.inbox = {}
        for topic, msg_type in LISTENED.items():
            self.inbox[topic] = Inbox()
            self.node.create_subscription(msg_type, topic, self.inbox[topic], topic_qos(topic))
        self.pub = {topic: self.node.create_publisher(msg_type, topic, topic_qos(topic))
                    for topic, (msg_type, _) in PUBLISHED.items()}
        self.snapshot_client = self.node.create_client(Trigger, 'sim/snapshot')
        self.adapt_client = self.node.create_client(Trigger, 'adaptation/adapt')
        self._sim_obstacles = []  # what sim_node last reported (it reports changes only)

    def close(self):
        """Destroy the node and shut the private context down."""
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    # ------------------------------------------------------------------ waiting
    def spin_for(self, seconds):
        """Spin for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.02, max(deadline - time.monotonic(), 0)))

    def wait(self, predicate, timeout, what, node=None):
        """Spin until ``predicate()`` returns a truthy value; return it.

        Raises
        ------
        DemoError
            After ``timeout`` s (naming ``what`` and the end of ``node``'s log), or as soon as
            a node process has exited.
        """
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value:
                return value
            self.group.check_alive()
            if time.monotonic() > deadline:
                detail = f'; the end of its log:\n{self.group.tail(node)}' if node else ''
                raise DemoError(f'timed out after {timeout:.0f} s waiting for {what}{detail}')
            self.executor.spin_once(timeout_sec=0.02)

    def _has_endpoint(self, node_name, kind, topic):
        """Return whether ``node_name`` has a subscription, publisher or service on ``topic``."""
        name = '/' + topic
        if kind == 'service':
            services = self.node.get_service_names_and_types_by_node(node_name, '/')
            return any(service == name for service, _ in services)
        infos = (self.node.get_subscriptions_info_by_topic(name) if kind == 'subscription'
                 else self.node.get_publishers_info_by_topic(name))
        return any(info.node_name == node_name for info in infos)

    def wait_ready(self, timeout=90.0, progress=print):
        """Wait until every node is up and reads what the user will publish."""
        pending = dict(READY_ENDPOINTS)

        def ready():
            for name, (kind, topic) in list(pending.items()):
                try:
                    if self._has_endpoint(name, kind, topic):
                        progress(f'{name} is up ({kind} {topic} seen)')
                        del pending[name]
                except Exception:  # noqa: B902 - node not in the graph yet
                    pass
            return not pending
        self.wait(ready, timeout, 'the nodes to start: ' + ', '.join(pending))
        for topic, (_, readers) in PUBLISHED.items():
            publisher = self.pub[topic]
            self.wait(lambda p=publisher, n=len(readers): p.get_subscription_count() >= n,
                      timeout, f'{len(readers)} readers of {topic} ({", ".join(readers)})')
        for client, node in ((self.snapshot_client, 'sim_node'),
                             (self.adapt_client, 'adaptation_node')):
            self.wait(client.service_is_ready, timeout, f'the {client.srv_name} service', node)
        self.wait(lambda: self.inbox['reward/weights'].last, timeout,
                  'the latched reward/weights of learning_node', 'learning_node')

    # ------------------------------------------------------------------ the scene
    def set_scene(self, scene, settle=0.3):
        """Publish the context and the obstacles; wait until sim_node shows them."""
        mark = self.inbox['sim/status'].mark()
        self.pub['task/context'].publish(String(data=scene.manipulated))
        self.pub['scene/obstacles'].publish(conversions.obstacle_markers(scene.obstacles))
        wanted = sorted((o.kind, tuple(np.round(o.center, 6).tolist()))
                        for o in scene.obstacles)

        def shown():
            for msg in self.inbox['sim/status'].since(mark):
                data = _json(msg)
                if data.get('status') != 'obstacles':
                    continue
                got = sorted((o['kind'], tuple(np.round(o['center'], 6).tolist()))
                             for o in data.get('obstacles', []))
                if got == wanted:
                    return True
            return False
        if wanted != self._sim_obstacles:
            self.wait(shown, 15.0, 'sim_node to show the new obstacles', 'sim_node')
            self._sim_obstacles = wanted
        self.spin_for(settle)  # the other readers got the same samples by now (loopback)

    # ------------------------------------------------------------------ imitation
    def request(self, start, goal, timeout=30.0):
        """Publish a task/request; return the imitation dict (times, y_D, std, stamp)."""
        marks = {t: self.inbox[t].mark() for t in ('imitation/trajectory', 'imitation/std',
                                                   'imitation/status')}
        self.pub['task/request'].publish(conversions.task_request_msg(start, goal, JOINTS))

        def answered():
            for msg in self.inbox['imitation/status'].since(marks['imitation/status']):
                data = _json(msg)
                if data.get('status') in ('rejected', 'error'):
                    raise DemoError(f'imitation_node refused the request: {data.get("reason")}')
            trajectories = self.inbox['imitation/trajectory'].since(
                marks['imitation/trajectory'])
            stds = {_stamp(m): m for m in self.inbox['imitation/std'].since(
                marks['imitation/std'])}
            for msg in reversed(trajectories):
                if _stamp(msg) in stds:
                    return msg, stds[_stamp(msg)]
            return None
        trajectory, std = self.wait(answered, timeout, 'imitation/trajectory and imitation/std',
                                    'imitation_node')
        times, y_D = conversions.trajectory_from_msg(trajectory, JOINTS)
        _, sigma = conversions.trajectory_from_msg(std, JOINTS)
        return {'times': times, 'y_D': y_D, 'std': sigma, 'stamp': _stamp(trajectory),
                'msg': trajectory}

    # ------------------------------------------------------------------ adaptation
    def wait_adaptation(self, stamp, marks, timeout=90.0):
        """Return (status dict, trajectory or None) of the adaptation of imitation ``stamp``."""
        seconds = stamp[0] + stamp[1] * 1e-9

        def reported():
            for msg in self.inbox['adaptation/status'].since(marks['adaptation/status']):
                data = _json(msg)
                if data.get('status') == 'rejected':
                    raise DemoError(f'adaptation_node rejected an input: {data.get("reason")}')
                if abs((data.get('imitation_stamp') or -1.0) - seconds) < 1e-6:
                    return data
            return None
        report = self.wait(reported, timeout, 'adaptation/status', 'adaptation_node')
        return report, self._adapted_trajectory(report, stamp, marks)

    def _adapted_trajectory(self, report, stamp, marks, timeout=10.0):
        """Return the published adapted trajectory (T, 7) of a report, None if unpublished."""
        if not report.get('published'):
            return None

        def published():
            for msg in reversed(self.inbox['adaptation/trajectory'].since(
                    marks['adaptation/trajectory'])):
                if _stamp(msg) == stamp:
                    return msg
            return None
        msg = self.wait(published, timeout, 'adaptation/trajectory', 'adaptation_node')
        return conversions.trajectory_from_msg(msg, JOINTS)[1]

    def marks(self):
        """Return the current message count of every listened topic."""
        return {topic: inbox.mark() for topic, inbox in self.inbox.items()}

    def readapt(self, stamp, timeout=90.0):
        """Call adaptation/adapt (latest inputs, latest weights); return (status, trajectory)."""
        marks = self.marks()
        future = self.adapt_client.call_async(Trigger.Request())
        response = self.wait(lambda: future.done() and future.result(), timeout,
                             'the adaptation/adapt service', 'adaptation_node')
        try:
            report = json.loads(response.message)
        except json.JSONDecodeError:
            raise DemoError(f'adaptation/adapt answered no JSON: {response.message!r}') from None
        return report, self._adapted_trajectory(report, stamp, marks)

    # ------------------------------------------------------------------ simulator
    def wait_execution(self, mark, duration, timeout=None):
        """Return the sim/execution report of the next trajectory after ``mark``."""
        timeout = self.execution_timeout + duration if timeout is None else timeout

        def finished():
            for msg in self.inbox['sim/execution'].since(mark):
                data = _json(msg)
                if data.get('status') == 'rejected':
                    raise DemoError(f'sim_node rejected the trajectory: {data.get("reason")}')
                if data.get('status') == 'preempted':
                    raise DemoError('sim_node: the execution was preempted '
                                    f'({data.get("reason")})')
                return data
            return None
        return self.wait(finished, timeout, 'sim/execution (the simulated run)', 'sim_node')

    def park(self, positions, timeout=10.0):
        """Put the simulated arm at rest at ``positions`` (sim/set_joints).

        What the person does before each run, moving the arm back in zero-G mode: every run
        then starts where its request starts (adaptation_node plans from joint_states and
        would otherwise have to plan an approach). Returns once joint_states show it there.
        """
        mark = self.inbox['joint_states'].mark()
        self.pub['sim/set_joints'].publish(conversions.joint_state_msg(positions, JOINTS))

        def there():
            return any(np.allclose(conversions.joint_state_positions(msg, JOINTS), positions,
                                   atol=1e-4)
                       for msg in self.inbox['joint_states'].since(mark))
        self.wait(there, timeout, 'joint_states at the parked pose', 'sim_node')

    def run_of(self, report, mark, duration):
        """Return the sim/execution report of an adapted run, or why none was sent.

        adaptation_node sends only what verifies as executed (``executed`` in its report);
        a refusal is shown as such instead of waiting for a run that never comes.
        """
        if report.get('executed') is False:
            return {'status': 'not sent', 'reason': report.get('execute_reason') or ''}
        return self.wait_execution(mark, duration)

    def execute(self, msg):
        """Forward a JointTrajectory to arm/joint_trajectory (start now); return the inbox mark."""
        mark = self.inbox['sim/execution'].mark()
        command = JointTrajectory(joint_names=list(msg.joint_names), points=list(msg.points))
        command.header.frame_id = msg.header.frame_id
        self.pub['arm/joint_trajectory'].publish(command)
        return mark

    def snapshot(self, target, timeout=30.0):
        """Render sim_node's scene (sim/snapshot) and move the PNG to ``target``; return it."""
        future = self.snapshot_client.call_async(Trigger.Request())
        response = self.wait(lambda: future.done() and future.result(), timeout,
                             'the sim/snapshot service', 'sim_node')
        if not response.success:
            raise DemoError(f'sim_node could not render a snapshot: {response.message}')
        target = Path(target)
        os.replace(response.message, target)
        return target

    # ------------------------------------------------------------------ feedback
    def _feedback_status(self, marks):
        """Return feedback_node's 'accepted' status since ``marks``; raise on a rejection."""
        for msg in self.inbox['feedback/status'].since(marks['feedback/status']):
            data = _json(msg)
            if data.get('status') == 'rejected':
                raise DemoError(f'feedback_node rejected the feedback: {data.get("reason")}')
            if data.get('status') == 'accepted':
                return data
        return None

    def _learning_status(self, marks):
        """Return learning_node's first 'updated', 'rejected' or 'error' status since marks."""
        for msg in self.inbox['learning/status'].since(marks['learning/status']):
            data = _json(msg)
            if data.get('status') in ('updated', 'rejected', 'error'):
                return data
        return None

    def give_feedback(self, trajectory, times, timeout=30.0):
        """Publish feedback/trajectory; return the learning/status 'updated' dict with extras.

        Returns
        -------
        dict
            learning_node's report (error, alpha, iteration, ...) plus ``weights`` (the new
            reward/weights table) and ``learning_error`` (the learning/error value).
        """
        deadline = time.monotonic() + timeout
        while True:
            marks = self.marks()
            self.pub['feedback/trajectory'].publish(conversions.trajectory_msg(
                trajectory, JOINTS, times=times, frame_id='base'))
            self.wait(lambda: self._feedback_status(marks), timeout,
                      'feedback/status from feedback_node', 'feedback_node')
            report = self.wait(lambda: self._learning_status(marks), timeout,
                               'learning/status from learning_node', 'learning_node')
            if report.get('status') == 'updated':
                break
            # Discovery is pairwise: learning_node may not have matched imitation_node's
            # latched topics yet. Give it a moment and correct again, as a user would.
            if 'has not been received' not in str(report.get('reason')) or \
                    time.monotonic() > deadline:
                raise DemoError(f'learning_node did not learn from the feedback: '
                                f'{report.get("status")}: {report.get("reason")}')
            self.spin_for(1.0)
        errors = self.wait(lambda: self.inbox['learning/error'].since(marks['learning/error']),
                           timeout, 'learning/error', 'learning_node')
        weights = self.wait(lambda: self.inbox['reward/weights'].since(marks['reward/weights']),
                            timeout, 'the updated reward/weights', 'learning_node')
        self.spin_for(0.3)  # adaptation_node reads the same latched sample (loopback)
        return {**report, 'learning_error': float(errors[-1].data),
                'weights': _json(weights[-1])}


def _stamp(msg):
    """Return a message header stamp as (sec, nanosec)."""
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


# ---------------------------------------------------------------------- the co-active loop
def _clearance(report):
    """Return the smallest obstacle clearance (m) of an adaptation status (None if none)."""
    values = [entry['clearance'] for entry in
              (report.get('clearances') or {}).get('obstacles') or []
              if entry.get('clearance') is not None]
    return min(values) if values else None


def _contact_groups(contacts):
    """Group contact entries as {'table', '<ns> body' or '<ns> zone': {links}}."""
    groups = {}
    for contact in contacts or []:
        what = ('table' if contact.get('kind') == 'table' else f'{contact.get("ns")} body'
                if contact.get('body_contact') else f'{contact.get("ns")} zone')
        link = str(contact.get('link')).replace('tool_point', 'tool point')
        groups.setdefault(what, set()).add(link)
    return '; '.join(f'{what}: {", ".join(sorted(links))}'
                     for what, links in sorted(groups.items()))


def _sim_result(execution):
    """Return a short text for a sim/execution report: status, collisions, tool clearance.

    Only ``collisions`` (a link touching an object's body, the tool point inside a safety
    sphere, or a link on the table) make an execution ``collided``; other links crossing a
    safety sphere are listed apart as zone intrusions.
    """
    if execution['status'] == 'not sent':
        return f'not sent by adaptation_node ({execution["reason"]})'
    parts = []
    collisions = _contact_groups(execution.get('collisions'))
    if collisions:
        parts.append(collisions)
    intrusions = _contact_groups([c for c in execution.get('zone_intrusions') or []
                                  if not c.get('collision')])
    if intrusions:
        parts.append(f'zone intrusions, not collisions: {intrusions}')
    clearances = [c['clearance'] for c in execution.get('min_tool_clearance') or []
                  if c.get('clearance') is not None]
    if clearances:
        parts.append(f'tool clearance {min(clearances):+.4f} m')
    if execution.get('final_error') is not None:
        parts.append(f'final error {execution["final_error"]:.3f} rad')
    return f'{execution["status"]} ({"; ".join(parts)})' if parts else execution['status']


def _check_adapted(report, trajectory, stage):
    """Raise DemoError unless an adaptation succeeded and was published."""
    if not report.get('success') or trajectory is None:
        raise DemoError(f'adaptation_node failed at "{stage}": status {report.get("status")}, '
                        f'reason: {report.get("reason")}')


class ScenarioRun:
    """One scenario of the loop: training situation with feedback, then a new situation.

    Parameters
    ----------
    client : LoopClient
    user : coadapt_ros.simulated_user.SimulatedUser
        The scripted user's preferences and feedback.
    kin : ArmKinematics
    spec : dict
        ``name``, ``title``, ``training`` and ``new``: each ``(scene, start, goal)``.
    snapshots : path
        Folder for the simulator snapshots.
    duration : float
        Trajectory duration (s, simulated), for the execution timeouts.
    progress : callable
        Called with one line per step.
    """

    def __init__(self, client, user, kin, spec, snapshots, duration, progress):
        self.client = client
        self.user = user
        self.kin = kin
        self.spec = spec
        self.name = spec['name']
        self.snapshots = Path(snapshots)
        self.duration = duration
        self.progress = lambda line: progress(f'{self.name}: {line}')
        self.stages = []
        self.situations = {}

    def stage(self, label, situation, trajectory, scene, **fields):
        """Record one row of the summary; return it."""
        context = self.user.context(scene)
        tool = self.kin.fk(trajectory)
        manners = [m for m in ('around', 'above')
                   if follows_manner(tool, scene, m, context.obstacle_kinds)]
        gap = clearance(tool, scene)
        manner = manners[0] if manners else 'neither'
        if gap < -COLLISION_TOLERANCE:  # through the safety zone: not a way of avoiding it
            manner, manners = 'through the zone', []
        from coadapt_ros.adaptation import body_check
        body = body_check(trajectory, scene, self.kin)   # whole arm: links from the bodies
        row = {'scenario': self.name, 'stage': label, 'situation': situation,
               'manner': manner, 'wanted': context.manner, 'follows': context.manner in manners,
               'tool_clearance': gap, 'body_clearance': min(body.clearance,
                                                            body.table_clearance), **fields}
        self.stages.append(row)
        return row

    def _snapshot(self, label):
        path = self.client.snapshot(self.snapshots / f'{self.name}_{label}.png')
        self.progress(f'snapshot {path}')
        return path

    def _imitate_and_adapt(self, situation, scene, start, goal):
        """Publish scene and request; return the imitation, adaptation report and trajectory."""
        self.client.set_scene(scene)
        self.client.park(start)
        marks = self.client.marks()
        imitation = self.client.request(start, goal)
        self.progress(f'{situation} situation: imitation_node answered ({len(imitation["y_D"])}'
                      f' points, max sigma {imitation["std"].max():.3f} rad)')
        report, trajectory = self.client.wait_adaptation(imitation['stamp'], marks)
        _check_adapted(report, trajectory, f'{situation} situation')
        self.progress(f'{situation} situation: adaptation {report["status"]} in '
                      f'{report["timings"]["total"]:.2f} s, min clearance '
                      f'{_clearance(report):.4f} m')
        self.situations[situation] = {'scene': scene, 'start': start, 'goal': goal,
                                      'y_D': imitation['y_D'], 'var_D': imitation['std'] ** 2,
                                      'times': imitation['times'], 'trajectories': {}}
        return imitation, report, trajectory, marks['sim/execution']

    def _row(self, label, situation, trajectory, report=None, execution=None, **fields):
        scene = self.situations[situation]['scene']
        self.situations[situation]['trajectories'][label] = trajectory
        return self.stage(label, situation, trajectory, scene,
                          status=report.get('status') if report else None,
                          solve_time=(report.get('timings') or {}).get('total') if report
                          else None,
                          clearance=_clearance(report) if report else None,
                          sim=_sim_result(execution) if execution else 'not run', **fields)

    def weights_of(self, table, scene):
        """Return the obstacle weights [distance, dev_x, dev_y, dev_z] used for ``scene``."""
        from coadapt_ros.nodes.adaptation_node import weights_from_table
        weights = weights_from_table(table or None, scene.manipulated, scene.obstacle_kinds())
        kind = self.user.context(scene).obstacle_kinds[0]
        return np.asarray(weights.obstacle[kind], dtype=float)

    def run(self, feedbacks, weights_table):
        """Run the scenario with up to ``feedbacks`` feedbacks; return the summary rows."""
        scene, start, goal = self.spec['training']
        imitation, report, adapted, mark = self._imitate_and_adapt('training', scene, start,
                                                                   goal)
        execution = self.client.run_of(report, mark, self.duration)
        self.progress(f'adapted (initial weights) ran in sim_node: {_sim_result(execution)}')
        self._row('adapted (initial weights)', 'training', adapted, report, execution,
                  weights=self.weights_of(weights_table, scene),
                  snapshot=self._snapshot('adapted_initial'))
        mark = self.client.execute(imitation['msg'])
        execution = self.client.wait_execution(mark, self.duration)
        self.progress(f'imitation forwarded to sim_node: {_sim_result(execution)}')
        self._row('imitation', 'training', imitation['y_D'], None, execution,
                  snapshot=self._snapshot('imitation'))
        self.stages.insert(0, self.stages.pop())  # the imitation row reads best first
        for iteration in range(1, feedbacks + 1):
            adapted, weights_table = self._feedback_round(iteration, adapted, imitation, scene)
            if adapted is None:
                break
        new_scene, new_start, new_goal = self.spec['new']
        imitation, report, adapted, mark = self._imitate_and_adapt('new', new_scene,
                                                                   new_start, new_goal)
        execution = self.client.run_of(report, mark, self.duration)
        self.progress(f'adapted (learned weights) ran in sim_node: {_sim_result(execution)}')
        self._row('imitation', 'new', imitation['y_D'])
        row = self._row('adapted (learned weights)', 'new', adapted, report, execution,
                        weights=self.weights_of(weights_table, new_scene),
                        snapshot=self._snapshot('learned'))
        self.progress(f'new situation: {row["manner"]} (the user wants {row["wanted"]})')
        return self.stages

    def _feedback_round(self, iteration, adapted, imitation, scene):
        """Give one feedback, learn, re-adapt and run; return (trajectory, weights table)."""
        situation = self.situations['training']
        answer = self.user.feedback(adapted, situation['y_D'], situation['var_D'], scene,
                                    self.kin)
        if answer.trajectory is None:
            self.progress(f'feedback {iteration}: the user is satisfied')
            return None, None
        learned = self.client.give_feedback(answer.trajectory, situation['times'])
        self.progress(f'feedback {iteration} (blend {answer.blend:.1f}): learning_node '
                      f'updated, error {learned["learning_error"]:.5f}, alpha '
                      f'{learned.get("alpha")}')
        self._row(f'feedback {iteration}', 'training', answer.trajectory,
                  error=learned['learning_error'],
                  weights=self.weights_of(learned['weights'], scene))
        self.client.park(situation['start'])
        mark = self.client.inbox['sim/execution'].mark()
        report, adapted = self.client.readapt(imitation['stamp'])
        _check_adapted(report, adapted, f're-adaptation after feedback {iteration}')
        execution = self.client.run_of(report, mark, self.duration)
        self.progress(f'adapted after feedback {iteration}: {report["status"]}, ran: '
                      f'{_sim_result(execution)}')
        self._row(f'adapted after feedback {iteration}', 'training', adapted, report,
                  execution, weights=self.weights_of(learned['weights'], scene))
        return adapted, learned['weights']


def node_params(output, real_time_factor=5.0, time_limit=30.0):
    """Return the parameters of every node of the demo (node name -> dict).

    Parameters
    ----------
    output : path
        The demo's output folder: the bag, the weights file and the snapshots go there.
    real_time_factor : float
        sim_node's simulated seconds per wall-clock second.
    time_limit : float
        adaptation_node's budget (s) per adaptation (generous: the machine is shared).
    """
    output = Path(output).resolve()
    return {
        'bag_recorder': {'output': str(output / 'bag'), 'storage': 'mcap'},
        'sim_node': {'real_time_factor': float(real_time_factor), 'start_mode': 'teleport',
                     'snapshot_dir': str(output / 'snapshots' / 'raw'),
                     # from high above the table: "around" and "over" read at a glance
                     'snapshot_size': [560, 420], 'camera_target': [0.74, 0.27, -0.1],
                     'camera_distance': 0.95, 'camera_yaw': 90.0, 'camera_pitch': -70.0},
        'imitation_node': {'demonstrations': ['shipped'], 'duration': 10.0, 'n_steps': 200},
        'adaptation_node': {'execute': True, 'time_limit': float(time_limit),
                            'service_timeout': 4.0 * float(time_limit)},
        'feedback_node': {'n_steps': 200},
        'learning_node': {'weights_file': str(output / 'weights.yaml'), 'rule': 'paper'},
    }


class Loop:
    """The nodes and the scripted user's client, for ``with Loop(...) as loop:``.

    Parameters
    ----------
    output : path
        Output folder (bag, weights, snapshots, logs, params).
    params : dict
        Node name -> parameters (see :func:`node_params`).
    env : dict
        Environment of the nodes (see :func:`ros_environment`).
    """

    def __init__(self, output, params, env):
        self.output = Path(output)
        self.group = NodeGroup(params, self.output, env)
        self.client = None
        self.statuses = {}

    def __enter__(self):
        """Start the node processes (they boot while the caller does other work)."""
        self.group.start()
        return self

    def connect(self, progress, timeout=90.0):
        """Create the scripted user's node and wait until every node is ready."""
        self.client = LoopClient(self.group)
        self.client.wait_ready(timeout, progress)

    def initial_weights(self):
        """Return the weight table learning_node published at start."""
        return _json(self.client.inbox['reward/weights'].last)

    def scenario(self, spec, user, kin, duration, progress):
        """Return a :class:`ScenarioRun` of ``spec`` on this loop."""
        snapshots = self.output / 'snapshots'
        snapshots.mkdir(parents=True, exist_ok=True)
        return ScenarioRun(self.client, user, kin, spec, snapshots, duration, progress)

    def close(self):
        """Close the client and stop the nodes (SIGINT); return name -> exit status."""
        if self.client is not None:
            try:
                self.client.close()
            finally:
                self.client = None
        if not self.statuses:
            self.statuses = self.group.stop()
        return self.statuses

    def __exit__(self, *exc):
        """Stop everything, whatever happened."""
        self.close()
