"""The co-active loop of ``make demo``: a scripted user goes through the paper's scenarios.

:class:`Loop` starts every node as its own process (:mod:`coadapt_ros.clients.launch`) and
connects the scripted user (:class:`~coadapt_ros.clients.scripted_user.ScriptedUser`);
:class:`ScenarioRun` runs one scenario: the training situation (adapted with the initial
weights, the imitation, feedback rounds, each re-adapted), then a new situation adapted with
the learned weights. Each step is a typed :class:`StageRow` (its :class:`Stage`, situation,
trajectory, manner judgement and what the nodes reported), which ``coadapt_ros.apps.demo`` turns
into the summary table and the figures.
"""

import dataclasses
import enum
from pathlib import Path

import numpy as np

from coadapt_ros.synthetic import scenarios
from coadapt_ros.clients.launch import DemoError, NodeGroup
from coadapt_ros.clients.scripted_user import ScriptedUser
from coadapt_ros.learning import weights_from_table


class Stage(enum.Enum):
    """What a row of the loop is (its value is the summary's label)."""

    IMITATION = 'imitation'
    INITIAL = 'adapted (initial weights)'
    FEEDBACK = 'feedback'
    READAPTED = 'adapted after feedback'
    LEARNED = 'adapted (learned weights)'
    INITIAL_IN_PROCESS = 'adapted (initial weights), in-process'


@dataclasses.dataclass
class StageRow:
    """One step of a scenario: a trajectory, how it avoids the obstacles, what ran.

    Attributes
    ----------
    scenario : str
        Scenario name (a key of :data:`coadapt_ros.synthetic.scenarios.SCENARIOS`).
    situation : {'training', 'new'}
    stage : Stage
    trajectory : numpy.ndarray, shape (T, 7)
    judgement : coadapt_ros.synthetic.scenarios.MannerJudgement
        Its manner (the tool path) against the user's wish.
    body_clearance : float
        The whole arm's clearance (m) from the objects' bodies and the table.
    iteration : int, optional
        The feedback round (FEEDBACK and READAPTED rows).
    status : str, optional
        adaptation_node's (or the in-process adaptation's) status.
    solve_time : float, optional
        Adaptation time (s).
    clearance : float, optional
        Smallest tool-point obstacle clearance (m) the adaptation reported.
    sim : str
        What sim_node's execution reported, or ``'not run'``.
    error : float, optional
        learning_node's learning error of a feedback.
    weights : numpy.ndarray, shape (4,), optional
        The obstacle weights [distance, dev_x, dev_y, dev_z] of the user's obstacle kind.
    snapshot : Path, optional
        sim_node's picture after the run.
    """

    scenario: str
    situation: str
    stage: Stage
    trajectory: np.ndarray
    judgement: scenarios.MannerJudgement
    body_clearance: float
    iteration: int = None
    status: str = None
    solve_time: float = None
    clearance: float = None
    sim: str = 'not run'
    error: float = None
    weights: np.ndarray = None
    snapshot: Path = None

    @property
    def label(self):
        """Return the stage's label, with the feedback round (e.g. ``'feedback 2'``)."""
        if self.iteration is None:
            return self.stage.value
        return f'{self.stage.value} {self.iteration}'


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
    client : ScriptedUser
    user : coadapt_ros.synthetic.simulated_user.SimulatedUser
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

    Attributes
    ----------
    rows : list of StageRow
        The steps, in the summary's order.
    situations : dict
        ``'training'`` and ``'new'`` -> :class:`coadapt_ros.synthetic.scenarios.Situation` (the
        nodes' imitation).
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
        self.rows = []
        self.situations = {}

    def stage(self, stage, situation, trajectory, **fields):
        """Record one :class:`StageRow` of ``situation`` (judged geometrically); return it."""
        from coadapt_ros.adaptation import body_check

        scene = self.situations[situation].scene
        judgement = scenarios.judge_manner(self.kin.fk(trajectory), scene,
                                           self.user.context(scene))
        body = body_check(trajectory, scene, self.kin)   # whole arm: links from the bodies
        row = StageRow(self.name, situation, stage, np.asarray(trajectory), judgement,
                       min(body.clearance, body.table_clearance), **fields)
        self.rows.append(row)
        return row

    def rows_of(self, situation, stage):
        """Return the rows of one situation and stage, in order."""
        return [row for row in self.rows if row.situation == situation and row.stage == stage]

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
        self.situations[situation] = scenarios.Situation(
            scene, np.asarray(start), np.asarray(goal), imitation['y_D'],
            imitation['std'] ** 2, imitation['times'])
        return imitation, report, trajectory, marks['sim/execution']

    def _row(self, stage, situation, trajectory, report=None, execution=None, **fields):
        return self.stage(stage, situation, trajectory,
                          status=report.get('status') if report else None,
                          solve_time=(report.get('timings') or {}).get('total') if report
                          else None,
                          clearance=_clearance(report) if report else None,
                          sim=_sim_result(execution) if execution else 'not run', **fields)

    def weights_of(self, table, scene):
        """Return the obstacle weights [distance, dev_x, dev_y, dev_z] used for ``scene``."""
        weights = weights_from_table(table or None, scene.manipulated, scene.obstacle_kinds())
        kind = self.user.context(scene).obstacle_kinds[0]
        return np.asarray(weights.obstacle[kind], dtype=float)

    def run(self, feedbacks, weights_table):
        """Run the scenario with up to ``feedbacks`` feedbacks; return the rows."""
        scene, start, goal = self.spec['training']
        imitation, report, adapted, mark = self._imitate_and_adapt('training', scene, start,
                                                                   goal)
        execution = self.client.run_of(report, mark, self.duration)
        self.progress(f'adapted (initial weights) ran in sim_node: {_sim_result(execution)}')
        initial_snapshot = self._snapshot('adapted_initial')
        mark = self.client.execute(imitation['msg'])
        execution_D = self.client.wait_execution(mark, self.duration)
        self.progress(f'imitation forwarded to sim_node: {_sim_result(execution_D)}')
        # the imitation row reads best first
        self._row(Stage.IMITATION, 'training', imitation['y_D'], None, execution_D,
                  snapshot=self._snapshot('imitation'))
        self._row(Stage.INITIAL, 'training', adapted, report, execution,
                  weights=self.weights_of(weights_table, scene), snapshot=initial_snapshot)
        for iteration in range(1, feedbacks + 1):
            readapted, table = self._feedback_round(iteration, adapted, imitation, scene)
            if readapted is None:   # satisfied: the weights stay those learned so far
                break
            adapted, weights_table = readapted, table
        new_scene, new_start, new_goal = self.spec['new']
        imitation, report, adapted, mark = self._imitate_and_adapt('new', new_scene,
                                                                   new_start, new_goal)
        execution = self.client.run_of(report, mark, self.duration)
        self.progress(f'adapted (learned weights) ran in sim_node: {_sim_result(execution)}')
        self._row(Stage.IMITATION, 'new', imitation['y_D'])
        row = self._row(Stage.LEARNED, 'new', adapted, report, execution,
                        weights=self.weights_of(weights_table, new_scene),
                        snapshot=self._snapshot('learned'))
        self.progress(f'new situation: {row.judgement.label} (the user wants '
                      f'{row.judgement.wanted})')
        return self.rows

    def _feedback_round(self, iteration, adapted, imitation, scene):
        """Give one feedback, learn, re-adapt and run; return (trajectory, weights table)."""
        situation = self.situations['training']
        answer = self.user.feedback(adapted, situation.y_D, situation.var_D, scene, self.kin)
        if answer.trajectory is None:
            self.progress(f'feedback {iteration}: the user is satisfied')
            return None, None
        learned = self.client.give_feedback(answer.trajectory, situation.times)
        self.progress(f'feedback {iteration} (blend {answer.blend:.1f}): learning_node '
                      f'updated ({learned.get("rule")} rule), error '
                      f'{learned["learning_error"]:.5f}, alpha {learned.get("alpha")}')
        self._row(Stage.FEEDBACK, 'training', answer.trajectory, iteration=iteration,
                  error=learned['learning_error'],
                  weights=self.weights_of(learned['weights'], scene))
        expected = weights_from_table(learned['weights'] or None, scene.manipulated,
                                      scene.obstacle_kinds())
        # parked before every call: a call answered with the old weights may have moved it
        report, adapted = self.client.readapt(imitation['stamp'], expected,
                                              park_at=situation.start)
        _check_adapted(report, adapted, f're-adaptation after feedback {iteration}')
        execution = self.client.run_of(report, self.client.execution_mark, self.duration)
        self.progress(f'adapted after feedback {iteration}: {report["status"]}, ran: '
                      f'{_sim_result(execution)}')
        self._row(Stage.READAPTED, 'training', adapted, report, execution, iteration=iteration,
                  weights=self.weights_of(learned['weights'], scene))
        return adapted, learned['weights']


class Loop:
    """The nodes and the scripted user's client, for ``with Loop(...) as loop:``.

    Parameters
    ----------
    output : path
        Output folder (bag, weights, snapshots, logs, params).
    params : dict
        Node name -> parameters (see :func:`coadapt_ros.clients.launch.node_params`).
    env : dict
        Environment of the nodes (see :func:`coadapt_ros.clients.launch.ros_environment`).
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
        self.client = ScriptedUser(watchdog=self.group)
        self.client.wait_ready(timeout, progress)

    def scenario(self, spec, user, kin, duration, progress):
        """Return a :class:`ScenarioRun` of ``spec`` on this loop."""
        snapshots = self.output / 'snapshots'
        snapshots.mkdir(parents=True, exist_ok=True)
        return ScenarioRun(self.client, user, kin, spec, snapshots, duration, progress)

    def close(self):
        """Close the client and stop the nodes (SIGINT); return name -> exit status."""
        try:
            if self.client is not None:
                try:
                    self.client.close()
                finally:
                    self.client = None
        finally:   # the nodes are stopped even if the client's shutdown fails
            if not self.statuses:
                self.statuses = self.group.stop()
        return self.statuses

    def __exit__(self, *exc):
        """Stop everything, whatever happened."""
        self.close()
