"""The receding-horizon driver and :func:`adapt`.

:func:`drive` is the one loop over the windows of a schedule (:func:`windows`: MPC windows of
``horizon`` samples keeping ``step`` each, or the whole trajectory as one window). For each
window it asks a window solver (the trust-region SQP, :class:`~coadapt_ros.adaptation.sqp.
SQPWindowSolver`, or the SLSQP reference, :class:`~coadapt_ros.adaptation.slsqp.
SLSQPWindowSolver`) for the window's samples, keeps them, and seeds the samples entering the
next window with the zero-action rollout. :func:`adapt` checks the inputs and the endpoints,
drives the configured schedule (the MPC guided by :func:`coarse_guide`) and, if the MPC
ends without a verified trajectory, the unguided MPC and then the whole-trajectory
fallback, and verifies the result.
"""

from dataclasses import dataclass, field, replace
import time

import numpy as np

from coadapt_ros.adaptation.config import AdaptationConfig
from coadapt_ros.adaptation.problem import Problem
from coadapt_ros.adaptation.results import AdaptationResult, RunResult
from coadapt_ros.adaptation.slsqp import SLSQPWindowSolver
from coadapt_ros.adaptation.sqp import SQPWindowSolver
from coadapt_ros.adaptation.verification import endpoint_problems, verify
from coadapt_ros.util.blas import one_blas_thread
from coadapt_ros.util.resampling import resample
from coadapt_ros.rewards import check_trajectory, reward, RewardWeights
from coadapt_ros.scene import Scene

#: The coarse guide's SQP: a few iterations to a loose tolerance place the arm on the side of
#: each body (the windows refine the plan); more halved no link scene's reward gap to the
#: whole-trajectory optimum and doubled the guide's time on the scenes that needed them.
GUIDE_SQP_ITERATIONS = 6
GUIDE_F_TOL = 1e-3
#: Window solvers by ``AdaptationConfig.solver``.
WINDOW_SOLVERS = {'osqp': SQPWindowSolver, 'slsqp': SLSQPWindowSolver}


@dataclass
class Window:
    """One window of a schedule: samples ``start + 1 .. start + length`` after ``y(start)``.

    Attributes
    ----------
    start : int
        The fixed sample before the window.
    length : int
        Window samples L.
    keep : int
        Samples kept (committed) after the solve.
    terminal : bool
        The window ends at the last sample (and carries the goal).
    times : ndarray, shape (L,)
        Time indices of the window's samples.
    """

    start: int
    length: int
    keep: int
    terminal: bool
    times: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.times = np.arange(self.start + 1, self.start + self.length + 1)

    @property
    def first(self):
        """Time index of the window's first sample."""
        return self.start + 1

    @property
    def rollout_time(self):
        """Time of the rollout sample after the window (None for the terminal window)."""
        return None if self.terminal else self.start + self.length + 1


def windows(T, config):
    """Yield the :class:`Window` s of a trajectory of T samples under ``config``'s schedule.

    ``mode='whole'``: the single window 1 .. T-1. ``mode='mpc'``: windows of ``horizon``
    samples, ``step`` kept each; when fewer than ``horizon`` samples would remain after the
    kept ones, the window is stretched to T-1 and kept whole, so the terminal constraint is
    always seen at least ``horizon`` samples ahead.
    """
    last = T - 1
    if config.mode == 'whole':
        yield Window(0, last, last, True)
        return
    i = 0
    while i < last:
        L = min(config.horizon, last - i)
        if last - (i + config.step) < config.horizon:
            L = last - i   # the next window would be a short terminal one: reach the goal
        terminal = i + L == last
        keep = L if terminal else config.step
        yield Window(i, L, keep, terminal)
        i += keep


def drive(problem, solver, deadline):
    """Run the receding horizon: solve ``problem``'s windows in order with ``solver``.

    Parameters
    ----------
    problem : Problem
        Its config gives the schedule (:func:`windows`).
    solver : SQPWindowSolver or SLSQPWindowSolver
        ``solver.solve(window, y, deadline)`` returns the window's ``WindowOutcome``.
    deadline : float
        ``time.perf_counter()`` past which no window starts (status 'time_limit').

    Returns
    -------
    RunResult
        Windows that converge or stop at their iteration limit go on; an infeasible or
        timed-out window stops the run, the samples after it filled with the imitation.
    """
    y = problem.initial_guess()
    step_times, iterations = [], []
    solves = admm = 0
    status, reason = 'converged', ''
    for window in windows(problem.T, problem.config):
        i = window.start
        if time.perf_counter() > deadline:
            status, reason = 'time_limit', f'time limit reached at sample {i}'
            y[i + 1:] = problem.y_D[i + 1:]
            break
        tic = time.perf_counter()
        outcome = solver.solve(window, y, deadline)
        y[window.times] = outcome.Y
        step_times.append(time.perf_counter() - tic)
        iterations.append(outcome.iterations)
        solves += outcome.qp_solves
        admm += outcome.qp_iterations
        if outcome.status not in ('converged', 'iteration_limit'):
            status, reason = outcome.status, f'window at sample {i}: {outcome.reason}'
            end = i + window.length
            y[end + 1:] = problem.y_D[end + 1:]
            break
        if outcome.status == 'iteration_limit':
            status = 'iteration_limit'
        if outcome.reason and not reason:
            reason = f'window at sample {i}: {outcome.reason}'
        # seed the samples entering the next window with the zero-action rollout
        after = i + window.length + 1
        for t in range(after, min(after + window.keep, problem.T)):
            if t == after and outcome.rollout is not None:
                y[t] = outcome.rollout   # the solver's: the same guess_next(y[t - 1], t)
            else:
                y[t] = problem.guess_next(y[t - 1], t)
    return RunResult(y, status, reason, np.array(step_times, dtype=float),
                     np.array(iterations, dtype=int), int(solves), int(admm))


@dataclass(frozen=True)
class _Inputs:
    """The checked inputs of one :func:`adapt` call."""

    y_D: np.ndarray
    var_D: np.ndarray
    scene: Scene
    weights: RewardWeights
    kin: object


def _check_adapt_inputs(y_D, var_D, scene, weights, kin, config):
    y_D = check_trajectory(y_D, 'y_D')
    var_D = check_trajectory(var_D, 'var_D', y_D.shape[0])
    if np.any(var_D < 0):
        raise ValueError('var_D must be non-negative')
    if not isinstance(scene, Scene):
        raise ValueError(f'scene must be a Scene, got {type(scene).__name__}')
    if not isinstance(weights, RewardWeights):
        raise ValueError(f'weights must be RewardWeights, got {type(weights).__name__}')
    n_joints = getattr(kin, 'n_joints', None)
    if not callable(getattr(kin, 'fk', None)) or n_joints is None:
        raise ValueError(f'kin must be an ArmKinematics, got {type(kin).__name__}')
    if n_joints != 7:
        raise ValueError(f'the kinematics must have 7 joints, got {n_joints}')
    config = config or AdaptationConfig()
    if not isinstance(config, AdaptationConfig):
        raise ValueError(f'config must be an AdaptationConfig, got {type(config).__name__}')
    return _Inputs(y_D, var_D, scene, weights, kin), config


def _run(inputs, config, deadline, guide=None):
    """Drive ``config``'s schedule with its window solver; return the ``RunResult``."""
    problem = Problem(inputs.y_D, inputs.var_D, inputs.scene, inputs.weights, inputs.kin,
                      config, guide)
    return drive(problem, WINDOW_SOLVERS[config.solver](problem), deadline)


def coarse_guide(inputs, config, deadline):
    """Return the guide (T, 7) of the receding horizon: the coarse whole-trajectory plan.

    The imitation is resampled onto ``config.guide_samples`` samples over the same duration,
    the smoothness weight scaled so that the coarse objective approximates the fine one
    (each coarse step spans k fine ones: ``w_C / k^2``), and the whole-trajectory SQP solved
    on it (``GUIDE_SQP_ITERATIONS``, ``GUIDE_F_TOL``); its deviation from the imitation,
    resampled back onto the T samples and added to it, is the guide. None where the coarse
    SQP ends without a plan (the receding horizon then runs unguided).
    """
    n, T = config.guide_samples, inputs.y_D.shape[0]
    if not n or n >= T:
        return None
    k = (T - 1) / (n - 1)
    weights = replace(inputs.weights, w_C=inputs.weights.w_C / (k * k))
    coarse = replace(config, mode='whole', whole_fallback=False,
                     f_tol=max(config.f_tol, GUIDE_F_TOL),
                     max_sqp_iterations=min(config.max_sqp_iterations, GUIDE_SQP_ITERATIONS))
    y_coarse = resample(inputs.y_D, n)
    problem = Problem(y_coarse, resample(inputs.var_D, n), inputs.scene, weights, inputs.kin,
                      coarse)
    run = drive(problem, SQPWindowSolver(problem), deadline)
    if run.status not in ('converged', 'iteration_limit'):
        return None
    # the deviation from the imitation is interpolated (the imitation's own curvature kept)
    return inputs.y_D + resample(run.trajectory - y_coarse, T)


def adapt(y_D, var_D, scene, weights, kin, config=None):
    """Adapt the imitation trajectory to the scene by maximising the reward under constraints.

    Parameters
    ----------
    y_D : array_like, shape (T, 7)
        Imitation mean (rad); ``y(0) = y_D(0)`` and ``y(T-1) = y_D(T-1)`` are kept.
    var_D : array_like, shape (T, 7)
        Imitation variance sigma^2 (>= 0).
    scene : Scene
    weights : RewardWeights
        Obstacle kinds absent from it count as zero weights.
    kin : ArmKinematics
    config : AdaptationConfig, optional

    Returns
    -------
    AdaptationResult
        Deterministic for equal inputs (unless the time limit interrupts).
    """
    with one_blas_thread():   # small matrices: see coadapt_ros.util.blas
        return _adapt(y_D, var_D, scene, weights, kin, config)


def _adapt(y_D, var_D, scene, weights, kin, config):
    """Run :func:`adapt` (BLAS already limited to one thread)."""
    started = time.perf_counter()
    inputs, config = _check_adapt_inputs(y_D, var_D, scene, weights, kin, config)
    problems = endpoint_problems(inputs.y_D, scene, kin, config)
    if problems:
        run = RunResult(inputs.y_D, 'invalid_input',
                        '; '.join(problems) + ': no feasible trajectory exists',
                        np.zeros(0), np.zeros(0, dtype=int), 0, 0)
        return _result(inputs, config, run, started)
    deadline = started + config.time_limit
    stages = {}
    guide = None
    if config.mode == 'mpc' and config.solver == 'osqp' and config.guide_samples:
        guide = coarse_guide(inputs, config, deadline)
        stages['guide'] = time.perf_counter() - started
    tic = time.perf_counter()
    result = _result(inputs, config, _run(inputs, config, deadline, guide), started)
    stages[config.mode] = time.perf_counter() - tic
    result = replace(result, stage_times=dict(stages))
    fallback = (config.whole_fallback and config.mode == 'mpc' and config.solver == 'osqp'
                and not result.success and result.status != 'time_limit')
    if not fallback:
        return result
    if guide is not None:
        # a guide whose coarse chords cut a body can pull the windows into it: the paper's
        # receding horizon, unguided, before the whole trajectory
        tic = time.perf_counter()
        unguided = _result(inputs, config, _run(inputs, config, deadline), started)
        stages['mpc unguided'] = time.perf_counter() - tic
        if unguided.success or unguided.status == 'time_limit':
            return replace(unguided, stage_times=stages,
                           reason=f'guided receding-horizon MPC failed ({result.reason}); '
                                  'solved unguided' + (f': {unguided.reason}'
                                                       if unguided.reason else ''))
    whole = replace(config, mode='whole')
    tic = time.perf_counter()
    # from the imitation: started from the failed receding horizon's trajectory, it lost a
    # random bench scene that it solves from the imitation
    rescued = _result(inputs, whole, _run(inputs, whole, deadline), started)
    stages['whole'] = time.perf_counter() - tic
    if not rescued.success:
        # the MPC's own failure names the first problem met; the time is the whole call's
        return replace(result, total_time=time.perf_counter() - started, stage_times=stages)
    return replace(rescued, stage_times=stages,
                   reason=f'receding-horizon MPC failed ({result.reason}); '
                          'solved by the whole-trajectory SQP fallback')


def _result(inputs, config, run, started):
    """Verify the run's trajectory and return the :class:`AdaptationResult`."""
    y = np.array(run.trajectory, dtype=float)
    y_D, kin = inputs.y_D, inputs.kin
    status, reason = run.status, run.reason
    check = verify(y, y_D, inputs.scene, kin, config)
    success = status in ('converged', 'iteration_limit') and check.ok
    if status in ('converged', 'iteration_limit') and not check.ok:
        status = 'infeasible' if status == 'converged' else status
        reason = (reason + '; ' if reason else '') + 'verification failed: ' + check.reason
    elif not check.ok and status != 'invalid_input':
        reason = (reason + '; ' if reason else '') + 'unverified: ' + check.reason
    value = reward(y, y_D, inputs.var_D, inputs.scene, inputs.weights, kin)
    states = np.linalg.solve(config.C, (y - y_D).T).T
    actions = (np.linalg.pinv(config.B) @ (states[1:] - states[:-1] @ config.A.T).T).T
    return AdaptationResult(
        trajectory=y, reward=value, status=status, success=bool(success), reason=reason,
        step_times=run.step_times, total_time=time.perf_counter() - started,
        sqp_iterations=run.sqp_iterations, qp_solves=run.qp_solves,
        qp_iterations=run.qp_iterations,
        min_clearance={k: float(c) for k, c in enumerate(check.min_clearance)},
        table_clearance=check.table_clearance, terminal_error=check.terminal_error,
        states=states, actions=actions, tool_path=kin.fk(y), mode=config.mode,
        solver=config.solver, body_clearance=check.body_clearance,
        body_table_clearance=check.body_table_clearance)
