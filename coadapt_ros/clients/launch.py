"""Start the nodes of ``make demo`` as processes: environment, entry points, parameter files.

:class:`NodeGroup` starts the console-script entry points (``bag_recorder`` first, so the bag
holds everything, then ``sim_node``, ``imitation_node``, ``adaptation_node``,
``feedback_node``, ``learning_node``) with ``--ros-args --params-file``, each with its own log
file, in its own session and with a parent-death signal, so no node outlives the demo; they
are stopped with SIGINT (then SIGTERM, then SIGKILL) in reverse order, each given the time its
own shutdown may take (:func:`stop_wait`: adaptation_node and learning_node join a worker that
may be inside an adaptation, in OSQP's C code).

The environment of the demo and its children (:func:`ros_environment`): DDS discovery on
loopback only (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and ``ROS_DOMAIN_ID`` from the
environment, or :data:`DEFAULT_DOMAIN_ID`. No rclpy here.
"""

import ctypes
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import yaml

#: ROS_DOMAIN_ID of the demo when the environment names none (the Makefile's default too).
DEFAULT_DOMAIN_ID = 37
#: Start order; stopped in reverse, so the recorder closes the bag last.
NODE_ORDER = ('bag_recorder', 'sim_node', 'imitation_node', 'adaptation_node',
              'feedback_node', 'learning_node')
#: Seconds a node is given after SIGINT to exit (more for :data:`WORKER_NODES`).
STOP_WAIT = 10.0
#: Nodes whose shutdown waits for a worker thread's adaptation, up to ``max(30 s, 2 x
#: time_limit)`` (:func:`coadapt_ros.nodes.adaptation_settings.join_timeout`).
WORKER_NODES = ('adaptation_node', 'learning_node')


def stop_wait(name, params):
    """Return how long (s) to wait after SIGINT before SIGTERM for node ``name``.

    A worker node's own shutdown waits up to ``max(30 s, 2 x time_limit)`` for its thread;
    stopping it sooner (SIGTERM, then SIGKILL) would end the process with the thread still in
    native code, the very thing that wait is for. Others get :data:`STOP_WAIT`.

    Parameters
    ----------
    name : str
        Node entry point.
    params : dict
        Its parameters (``time_limit`` read for :data:`WORKER_NODES`).
    """
    if name not in WORKER_NODES:
        return STOP_WAIT
    from coadapt_ros.adaptation import AdaptationConfig
    from coadapt_ros.nodes.adaptation_settings import join_timeout  # imports rclpy: only here
    return join_timeout(params.get('time_limit', AdaptationConfig.time_limit)) + STOP_WAIT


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
    stop_timeout : float
        Seconds :meth:`stop` waits after SIGINT (see :func:`stop_wait`).
    """

    def __init__(self, name, params_file, log_path, env, stop_timeout=STOP_WAIT):
        self.name = name
        self.argv = [executable(name), '--ros-args', '--params-file', str(params_file)]
        self.log_path = Path(log_path)
        self.env = env
        self.stop_timeout = float(stop_timeout)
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

    def stop(self, timeout=None):
        """Stop with SIGINT (SIGTERM, then SIGKILL if it hangs); return the exit status.

        ``timeout``: seconds to wait after SIGINT (:attr:`stop_timeout` when None).
        """
        if self.process is None:
            return None
        timeout = self.stop_timeout if timeout is None else timeout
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
            own = params.get(name, {})
            params_file = write_params_file(folder / 'params' / f'{name}.yaml', own)
            self.nodes[name] = NodeProcess(name, params_file, folder / 'logs' / f'{name}.log',
                                           env, stop_timeout=stop_wait(name, own))
        self.statuses = {}

    def start(self):
        """Start every node; return self. If one cannot start, those started are stopped."""
        try:
            for node in self.nodes.values():
                node.start()
        except BaseException:
            self.stop()
            raise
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
        # the checked rule re-adapts as adaptation_node adapts: the same time budget
        'learning_node': {'weights_file': str(output / 'weights.yaml'),
                          'time_limit': float(time_limit)},
    }
