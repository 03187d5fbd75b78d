"""Results: of one window solve, of a receding-horizon run, and of :func:`adapt`."""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class WindowOutcome:
    """What a window solver returns for one window.

    Attributes
    ----------
    Y : ndarray, shape (L, 7)
        The window's samples after the solve.
    status : str
        'converged', 'iteration_limit' (both go on to the next window), 'infeasible' or
        'time_limit' (the run stops).
    reason : str
        Explanation (empty on a clean convergence).
    iterations : int
        SQP iterations (SLSQP: its iterations).
    qp_solves : int
        QPs solved (SLSQP: its iterations).
    qp_iterations : int
        ADMM iterations over the window's OSQP solves.
    rollout : ndarray, shape (7,) or None
        The zero-action rollout sample after the window (from ``Y[-1]``), if the solver
        computed it.
    """

    Y: np.ndarray
    status: str
    reason: str
    iterations: int
    qp_solves: int = 0
    qp_iterations: int = 0
    rollout: np.ndarray = None


@dataclass
class RunResult:
    """A receding-horizon run over the windows of one schedule (see ``driver.drive``).

    Attributes
    ----------
    trajectory : ndarray, shape (T, 7)
    status, reason : str
        As in :class:`AdaptationResult`, before verification.
    step_times : ndarray, shape (W,)
        Wall-clock seconds of each window solve.
    sqp_iterations : ndarray, shape (W,)
    qp_solves, qp_iterations : int
        Totals over the windows.
    """

    trajectory: np.ndarray
    status: str
    reason: str
    step_times: np.ndarray
    sqp_iterations: np.ndarray
    qp_solves: int
    qp_iterations: int


@dataclass(frozen=True)
class AdaptationResult:
    """Output of :func:`~coadapt_ros.adaptation.adapt`.

    Attributes
    ----------
    trajectory : ndarray, shape (T, 7)
        Adapted joint trajectory (always filled; only trustworthy when ``success``).
    reward : float
        ``f(trajectory)`` under the given weights.
    status : str
        One of 'converged', 'iteration_limit' (some window stopped at its iteration limit),
        'infeasible' (no verified feasible trajectory found), 'time_limit', 'invalid_input'
        (e.g. start or goal inside an obstacle or below the table).
    success : bool
        True only if the trajectory passed :func:`~coadapt_ros.adaptation.verify` and status
        is 'converged' or 'iteration_limit'.
    reason : str
        Human-readable explanation (empty on a clean success).
    step_times : ndarray, shape (W,)
        Wall-clock seconds of each window solve.
    total_time : float
        Wall-clock seconds of the whole call.
    sqp_iterations : ndarray, shape (W,)
        SQP iterations per window.
    qp_solves : int
        Number of QPs solved (OSQP) or SLSQP iterations (reference solver).
    qp_iterations : int
        Total ADMM iterations over all OSQP solves (0 for SLSQP).
    min_clearance : dict of int to float
        Per obstacle index: ``min_t ||E(y(t)) - O_k|| - d_k`` (m, >= -1 mm when verified).
    table_clearance : float
        Lowest tool height above the table plane (m).
    terminal_error : float
        ``max |y(T-1) - y_D(T-1)|`` (rad).
    states, actions : ndarray, shapes (T, n), (T-1, m)
        ``z(t) = C^-1 (y(t) - y_D(t))`` and ``a(t) = B^+ (z(t+1) - A z(t))``.
    tool_path : ndarray, shape (T, 3)
        Tool points of the trajectory.
    mode, solver : str
        The mode that produced the trajectory ('whole' after the fallback) and the solver.
    body_clearance : float
        Whole arm: ``min ||c_s(y(t)) - O_k|| - r_s - body_k`` over time, collision spheres and
        obstacles (m; negative: a link enters an object's body; inf without obstacles).
        Reported whether or not ``whole_arm`` constrained it.
    body_table_clearance : float
        Lowest collision sphere's height above the table surface (m, its bottom).
    stage_times : dict of str to float
        Wall-clock seconds of each stage run: 'guide' (the coarse whole-trajectory plan),
        'mpc' (the receding horizon and its verification), 'mpc unguided' (the receding
        horizon again without the guide, after a guided run that did not verify), 'whole'
        (the whole-trajectory SQP: ``mode='whole'``, or the fallback after the MPC).
    """

    trajectory: np.ndarray
    reward: float
    status: str
    success: bool
    reason: str
    step_times: np.ndarray
    total_time: float
    sqp_iterations: np.ndarray
    qp_solves: int
    qp_iterations: int
    min_clearance: dict
    table_clearance: float
    terminal_error: float
    states: np.ndarray
    actions: np.ndarray
    tool_path: np.ndarray
    mode: str = 'mpc'
    solver: str = 'osqp'
    body_clearance: float = np.inf
    body_table_clearance: float = np.inf
    stage_times: dict = field(default_factory=dict)

    @property
    def mean_step_time(self):
        """Return the mean wall-clock seconds per window solve."""
        return float(np.mean(self.step_times)) if self.step_times.size else 0.0
