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
import tempfile
import time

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


def _param_text(value):
    """Return a ``-p name:=value`` value as the YAML rcl parses (strings quoted if needed)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text[:-4].strip() if text.endswith('\n...') or text.endswith(' ...') else text


def ros_args(params_file=None, params=None, remaps=None, node_name=None, log_level=None):
    """Return the ``--ros-args`` argument list of a node process.

    Parameters
    ----------
    params_file : path, optional
        ``--params-file``.
    params : dict, optional
        ``-p name:=value`` overrides.
    remaps : dict, optional
        ``-r old:=new`` remappings.
    node_name : str, optional
        ``-r __node:=`` remapping.
    log_level : str, optional
        ``--log-level`` (e.g. ``'debug'``).

    Returns
    -------
    list of str
    """
    args = ['--ros-args']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for name, value in (params or {}).items():
        args += ['-p', f'{name}:={_param_text(value)}']
    for old, new in (remaps or {}).items():
        args += ['-r', f'{old}:={new}']
    if node_name is not None:
        args += ['-r', f'__node:={node_name}']
    if log_level is not None:
        args += ['--log-level', log_level]
    return args


class NodeProcess:
    """One node entry point run as a child process, its output in a log file.

    The child runs in its own session and gets SIGTERM when this process dies (no orphans);
    it is stopped with SIGINT, then SIGTERM, then SIGKILL if it hangs.

    Parameters
    ----------
    name : str
        Entry point (e.g. ``'sim_node'``) or a path to an executable.
    params_file : path, optional
        Passed as ``--params-file``.
    params, remaps, node_name, log_level : optional
        The rest of its ``--ros-args`` (:func:`ros_args`).
    extra_args : sequence of str
        Arguments placed before ``--ros-args``.
    env : dict, optional
        Its environment (:func:`ros_environment` when None).
    log_path : path, optional
        stdout and stderr of the process; a temporary file (removed by :meth:`close`) when
        None.
    stop_timeout : float
        Seconds :meth:`stop` waits after the first signal (see :func:`stop_wait`).
    """

    def __init__(self, name, params_file=None, params=None, remaps=None, extra_args=(),
                 env=None, node_name=None, log_level=None, log_path=None,
                 stop_timeout=STOP_WAIT):
        path = str(name) if os.sep in str(name) else executable(name)
        self.name = Path(path).name
        self.argv = [path, *extra_args,
                     *ros_args(params_file, params, remaps, node_name, log_level)]
        self.env = ros_environment() if env is None else env
        self._temporary = log_path is None
        if self._temporary:
            handle, log_path = tempfile.mkstemp(prefix=f'{self.name}_', suffix='.log')
            os.close(handle)
        self.log_path = Path(log_path)
        self.stop_timeout = float(stop_timeout)
        self.process = None

    def start(self):
        """Start the process; return self."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, 'wb') as log:   # the child writes to its own copy
            self.process = subprocess.Popen(self.argv, stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, env=self.env,
                                            start_new_session=True,
                                            preexec_fn=_die_with_parent)
        return self

    @property
    def alive(self):
        """Return whether the process is running."""
        return self.process is not None and self.process.poll() is None

    def log(self):
        """Return everything the process has written to stdout and stderr so far."""
        try:
            return self.log_path.read_text(errors='replace')
        except OSError:
            return ''

    def tail(self, lines=12):
        """Return the last ``lines`` lines of the log."""
        return '\n'.join(self.log().splitlines()[-lines:])

    def wait_for_log(self, text, timeout=10.0):
        """Wait until ``text`` appears in the output; return whether it did."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.log():
                return True
            if not self.alive:
                return text in self.log()
            time.sleep(0.05)
        return False

    def wait(self, timeout=10.0):
        """Wait for the process to exit; return its status (None on timeout)."""
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, sig=signal.SIGINT, timeout=None):
        """Stop with ``sig`` (then SIGTERM, then SIGKILL if it hangs); return the exit status.

        ``timeout``: seconds to wait after ``sig`` (:attr:`stop_timeout` when None).
        """
        if self.process is None:
            return None
        timeout = self.stop_timeout if timeout is None else timeout
        for number, wait in ((sig, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.process.poll() is not None:
                break
            try:
                self.process.send_signal(number)
                self.process.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
            except ProcessLookupError:
                break
        return self.process.poll()

    def close(self):
        """Stop the process if needed and remove a temporary log."""
        self.stop()
        if self._temporary:
            self.log_path.unlink(missing_ok=True)

    def __enter__(self):
        """Start the process and return self."""
        return self.start()

    def __exit__(self, exc_type, *exc):
        """Stop the process; print its log when the block failed, to explain why."""
        self.stop()
        if exc_type is not None:
            sys.stderr.write(f'--- log of {self.name} ---\n{self.log()}\n')
        self.close()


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
            self.nodes[name] = NodeProcess(name, params_file, env=env,
                                           log_path=folder / 'logs' / f'{name}.log',
                                           stop_timeout=stop_wait(name, own))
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
