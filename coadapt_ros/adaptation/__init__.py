"""Movement adaptation (paper Section IV-B): MPC maximising the reward as sequential QPs (OSQP).

Problem. Given the imitation mean ``y_D`` (T, 7) and variance ``var_D`` (T, 7), a scene and
reward weights, find ``y`` (T, 7) with ``y(0) = y_D(0)`` maximising ``f(y) = w . phi(y)``
(:mod:`coadapt_ros.rewards`) subject to joint limits, ``||E(y(t)) - O_k|| >= d_k`` for every
obstacle, the tool above the table plane, ``y(T-1) = y_D(T-1)``, (optionally) joint velocity
limits for a trajectory of ``duration`` seconds and (``whole_arm``) every link of the arm out
of the objects' bodies and above the table.

Dynamics and the state. The paper's ``z(t+1) = A z(t) + B a(t), y = C z`` with ``A = 0.9 I,
B = C = I`` (from Ghalamzan et al. 2015). Here the state is the deviation from the imitation,
``y(t) = y_D(t) + C z(t)``: ``z = 0`` is the imitation itself, and with no action the deviation
decays by A each step (A = 0.9 I is stable, so an adaptation relaxes back onto the
demonstrated movement). The actions are unbounded and the paper's reward does not price them,
so with B of full row rank and C invertible every output sequence is reachable and the optimum
over actions equals the optimum over outputs; the optimiser therefore works on ``y`` directly
(states eliminated, "condensed" form) and recovers ``a(t) = B^+ (z(t+1) - A z(t))`` for the
result. A enters through the zero-action rollout that seeds each new sample entering the MPC
window, ``z(t+1) = A z(t)``.

MPC (``mode='mpc'``). At sample i (y(0..i) fixed) the window ``i+1 .. i+L``, ``L = T_p``, is
optimised and its first ``step`` samples are kept; the next window starts from the shifted
solution (the zero-action rollout seeds the new samples) and the shifted OSQP duals. When fewer
than T_p samples would remain after the kept ones, the window is stretched to T-1 and carries
the terminal constraint; it is then kept whole, because the shrinking windows that would follow
re-solve tails of the same problem and, by the principle of optimality, return the same
samples. So the terminal constraint is always seen at least T_p samples ahead and the window
never shrinks below T_p. ``mode='whole'`` solves the single window 1 .. T-1 (one SQP over the
whole trajectory, same constraints and model).

SQP per window (TrajOpt-style). The iterate Y is linearised: obstacle constraints as
``n^T J dY + s >= d_k + margin - ||E - O_k||`` (n the unit vector from the centre; the same
feasible set as the paper's ``||E - O_k||^2 >= d_k^2``, better scaled, and conservative in task
space since the distance is convex in E), the table as ``J_z dY + s >= h_min - E_z``, slacks
``s >= 0`` priced by an exact l1 penalty mu (raised tenfold while violations remain), terminal
``|Y(T-1) + dY - y_D(T-1)| <= e`` priced by ``terminal_penalty`` (never falsely infeasible).
All are re-linearised at every SQP iterate. The imitation and smoothness terms are exact
quadratics; the response terms get a convex Gauss-Newton model ``J^T [H_E]_+ J`` (task-space
Hessian with negative eigenvalues clipped) plus their exact gradient; the active obstacle
constraints add their (sphere) curvature weighted by the previous multipliers, kept convex. A
box trust region bounds dY; a step is accepted if the exact l1 merit improves by at least
``accept_ratio`` of the predicted improvement. Joint limits and velocity limits are linear and
hard. Each window length has one OSQP solver whose sparsity pattern is fixed at setup; later
solves only ``update(q, l, u, Px, Ax)`` and warm-start; every status is checked. Before OSQP,
a few active-set rounds start from the previous QP's active set (shifted with the window) and
solve the model's KKT system with those rows as equalities (banded Cholesky of the Hessian,
Schur complement on the active rows); a point meeting every row with multipliers of the right
sign is the convex QP's exact solution. Consecutive windows share 10 of 11 samples, so their
active sets rarely change and OSQP is left with the few QPs whose active set does not settle.
A window converges when the QP predicts no improvement; after an accepted step inside the
trust region, the confirming QP is skipped when the model predicted the merit change, the
iterate is feasible and either its Lagrangian gradient is small or weak duality bounds the
next QP's improvement below the tolerance.

Whole arm (``whole_arm``, beyond the paper). Every collision sphere s of the arm
(:meth:`ArmKinematics.collision_spheres`) keeps ``||c_s(y) - O_k|| >= r_s + body_k`` from every
object and its bottom ``body_table_margin`` above the table. These are one more kind of row
of the window QP, the body rows: M slots per sample (``body_rows``), filled at each iterate
with the sphere-object and sphere-table pairs nearest to contact (gap below
``body_check_distance``; at most two spheres of one rigid body per object), each linearised
like the tool rows and l1-slacked (:func:`_body_slots`). A window none of whose spheres is
near uses the tool-only QP, unchanged; one whose iterate comes near switches to the QP with
body rows (same solver class, its own fixed pattern, the duals carried over). The merit and
the verification count every pair, so a step that pushes an unmodelled pair into contact is
judged by its true violation and the next QP models the pair.

The result is verified with exact FK (:func:`verify`, whole arm by :func:`body_check`) before
success is reported.
"""

from dataclasses import dataclass, field, replace
from functools import partial
import time
from types import SimpleNamespace

import numpy as np
import osqp
from scipy.linalg.lapack import dpbtrf, dpbtrs, dpotrf, dpotrs, dtbtrs
import scipy.sparse as sp

from coadapt_ros.kinematics import ChainPass
from coadapt_ros.rewards import (check_trajectory, imitation_scale, reward, response_model,
                                 RewardWeights)
from coadapt_ros.scene import Scene

STATUSES = ('converged', 'iteration_limit', 'infeasible', 'time_limit', 'invalid_input')
_SOLVED = osqp.SolverStatus.OSQP_SOLVED
# window QP index patterns by (L, terminal, K, velocity limits, dense blocks), see _WindowQP
_PATTERNS = {}


def _identity():
    return np.eye(7)


def _a_default():
    return 0.9 * np.eye(7)


#: Adaptation modes: receding-horizon MPC windows, or one SQP over the whole trajectory.
MODES = ('mpc', 'whole')


@dataclass(frozen=True)
class AdaptationConfig:
    """Settings of :func:`adapt` (defaults: the paper's MPC, tolerances for exact results).

    Parameters
    ----------
    A, B, C : ndarray
        System matrices, shapes (n, n), (n, m), (7, n); C must be square and invertible and B of
        full row rank (see the module notes). Default ``0.9 I, I, I``.
    horizon : int
        Prediction horizon T_p (samples), default 11.
    step : int
        Samples kept per MPC solve (1 = classic receding horizon; the authors applied T_p).
    mode : {'mpc', 'whole'}
        Receding-horizon windows, or one SQP over the whole trajectory.
    solver : {'osqp', 'slsqp'}
        Sequential QPs with OSQP, or the reference: ``scipy.optimize.minimize(method='SLSQP')``
        on each window's nonlinear problem (the analogue of the paper's fmincon).
    max_sqp_iterations : int
        SQP iterations per window (accepted or rejected steps, penalty raises included).
    trust_region, trust_region_min, trust_region_max : float
        Initial, smallest and largest box trust-region radius (rad).
    accept_ratio : float
        Minimum actual / predicted merit improvement to accept a step.
    penalty, penalty_max : float
        Initial and largest l1 penalty mu on constraint violation (reward units per m).
    terminal_penalty : float
        l1 penalty on the terminal error (reward units per rad).
    obstacle_margin, table_margin : float
        Extra clearance (m) the optimiser aims for beyond d_k and above the table.
    velocity_limits : bool
        Enforce ``|y(t+1) - y(t)| <= velocity_scale * v_max * duration / (T - 1)``.
    duration : float
        Trajectory duration (s) for the velocity limits.
    velocity_scale : float
        Fraction of the arm's velocity limits to use (0, 1].
    time_limit : float
        Wall-clock budget (s) of one :func:`adapt` call; past it the status is 'time_limit'.
    whole_fallback : bool
        If the receding-horizon MPC ends without a verified trajectory (a greedy window can
        leave the next one no feasible move), solve one whole-trajectory SQP from the
        imitation within the rest of the time budget; the result says so (``mode='whole'``,
        ``reason``). Only applies to ``mode='mpc'`` with OSQP.
    f_tol, step_tol, constraint_tol, kkt_tol : float
        Window convergence: either the predicted merit improvement is below
        ``f_tol * max(1, |merit|)`` or the step is below ``step_tol`` (rad); or, after an
        accepted step strictly inside the trust region, the model predicted the merit change
        to ``f_tol``, the violation is below ``constraint_tol`` (m) and the Lagrangian gradient
        at the new iterate (QP multipliers) is below ``kkt_tol`` times the initial gradient
        scale (this saves the confirming QP where the model is exact).
    eps_abs, eps_rel, eps_fallback, osqp_max_iter, osqp_scaling, polish
        OSQP settings. ADMM runs to ``eps_abs/eps_rel`` only to find the active set; the
        polished solution (an exact solve of the reduced KKT system) is what is used. If
        polishing does not succeed the QP is solved again to ``eps_fallback``, so no loose
        ADMM iterate reaches the SQP. Ruiz scaling is off (``osqp_scaling=0``): these small
        windows are well scaled already and scaling made ADMM need ten times the iterations.
        Every step still passes the exact merit test, and the result exact verification.
    active_set_rounds : int
        Active-set rounds tried on each window QP before OSQP (0: always OSQP). Starting
        from the previous QP's active set, a round solves the model's KKT system with the
        active rows as equalities (banded Cholesky); a point that meets every row with
        multipliers of the right sign is the convex QP's exact solution. Most windows of a
        receding horizon keep their active set, so this skips most OSQP calls; the result is
        the same QP solution (tested against OSQP). MPC windows only: the rounds use dense
        constraint rows, too large for ``mode='whole'``.
    clearance_tol, terminal_tol, limit_tol : float
        Verification tolerances: clearance >= d_k - clearance_tol (m), tool height >= table -
        clearance_tol, terminal error <= terminal_tol (rad), limits within limit_tol (rad).
    whole_arm : bool
        Keep every link out of the objects' bodies and above the table: each collision
        sphere s of the arm (:meth:`ArmKinematics.collision_spheres`) at least ``r_s +
        body_k`` from every centre O_k and above the table, as body rows of the same window
        QPs (see :func:`_body_slots`), and verified with exact FK. False: the paper's
        tool-point constraints only (``body_clearance`` is still reported).
    body_margin, body_table_margin : float
        Extra clearance (m) the optimiser aims for beyond ``r_s + body_k`` (5 mm: a link's
        chord between two samples, as a controller interpolates them, dips a few mm deeper
        than the samples, and adaptation_node checks the command between its points), and for
        the spheres above the table (the simulator reports a
        link within 2 mm of the table).
    body_rows : int
        Body-row slots per window sample: the nearest sphere-object and sphere-table pairs.
    body_check_distance : float
        Pairs with a gap below this (m) at the iterate may enter the QP; every pair is in the
        merit and in the verification.
    body_eps_fallback : float
        ``eps_fallback`` of QPs with body rows: their active rows are often degenerate (a
        link pressed against an object while the trust region binds), where ADMM takes
        tens of thousands of iterations to 1e-7; the merit test and the exact verification
        still judge every step.
    """

    A: np.ndarray = field(default_factory=_a_default)
    B: np.ndarray = field(default_factory=_identity)
    C: np.ndarray = field(default_factory=_identity)
    horizon: int = 11
    step: int = 1
    mode: str = 'mpc'
    solver: str = 'osqp'
    max_sqp_iterations: int = 30
    trust_region: float = 0.2
    trust_region_min: float = 1e-6
    trust_region_max: float = 1.0
    accept_ratio: float = 0.25
    penalty: float = 1e2
    penalty_max: float = 1e6
    terminal_penalty: float = 1e3
    obstacle_margin: float = 1e-4
    table_margin: float = 0.02
    velocity_limits: bool = True
    duration: float = 10.0
    velocity_scale: float = 1.0
    time_limit: float = 10.0
    whole_fallback: bool = True
    f_tol: float = 1e-4
    kkt_tol: float = 1e-2
    step_tol: float = 1e-7
    constraint_tol: float = 1e-6
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    eps_fallback: float = 1e-7
    osqp_max_iter: int = 20000
    osqp_scaling: int = 0
    polish: bool = True
    active_set_rounds: int = 8
    clearance_tol: float = 1e-3
    terminal_tol: float = 1e-4
    limit_tol: float = 1e-5
    whole_arm: bool = True
    body_margin: float = 5e-3
    body_table_margin: float = 0.003
    body_rows: int = 4
    body_check_distance: float = 0.02
    body_eps_fallback: float = 1e-5

    def __post_init__(self):
        for name in ('A', 'B', 'C'):
            value = np.array(getattr(self, name), dtype=float)
            if value.ndim != 2 or not np.all(np.isfinite(value)):
                raise ValueError(f'{name} must be a finite 2-D matrix, got shape {value.shape}')
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.C.shape != (7, n) or self.B.shape[0] != n:
            raise ValueError(f'A (n, n), B (n, m), C (7, n) expected, got {self.A.shape}, '
                             f'{self.B.shape}, {self.C.shape}')
        if n != 7 or np.linalg.matrix_rank(self.C) < 7:
            raise ValueError('C must be an invertible 7 x 7 matrix: y = y_D + C z maps the '
                             'state one-to-one onto joint positions')
        if np.linalg.matrix_rank(self.B) < n:
            raise ValueError('B must have full row rank so that every output sequence is '
                             'reachable (the optimiser works on y directly)')
        for name in ('horizon', 'step', 'max_sqp_iterations', 'osqp_max_iter', 'body_rows'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f'{name} must be a positive integer, got {value!r}')
        rounds = self.active_set_rounds
        if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 0:
            raise ValueError(f'active_set_rounds must be an integer >= 0, got {rounds!r}')
        if self.step > self.horizon:
            raise ValueError(f'step ({self.step}) cannot exceed the horizon ({self.horizon})')
        if self.mode not in MODES:
            raise ValueError(f"mode must be 'mpc' or 'whole', got {self.mode!r}")
        if self.solver not in ('osqp', 'slsqp'):
            raise ValueError(f"solver must be 'osqp' or 'slsqp', got {self.solver!r}")
        positive = ('trust_region', 'trust_region_min', 'trust_region_max', 'penalty',
                    'penalty_max', 'terminal_penalty', 'duration', 'time_limit', 'f_tol',
                    'step_tol', 'constraint_tol', 'kkt_tol', 'eps_abs', 'eps_rel', 'eps_fallback',
                    'body_eps_fallback',
                    'clearance_tol',
                    'terminal_tol', 'velocity_scale')
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a positive finite number, got {value!r}')
        if not isinstance(self.whole_arm, (bool, np.bool_)):
            raise ValueError(f'whole_arm must be True or False, got {self.whole_arm!r}')
        if not np.isfinite(self.body_check_distance) or self.body_check_distance <= 0:
            raise ValueError('body_check_distance must be a positive finite number, got '
                             f'{self.body_check_distance!r}')
        for name in ('obstacle_margin', 'table_margin', 'limit_tol', 'body_margin',
                     'body_table_margin'):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)!r}')
        if not 0 < self.accept_ratio < 1:
            raise ValueError(f'accept_ratio must be in (0, 1), got {self.accept_ratio}')
        if self.velocity_scale > 1:
            raise ValueError(f'velocity_scale must be in (0, 1], got {self.velocity_scale}')


@dataclass(frozen=True)
class Verification:
    """Exact-FK check of a trajectory (see :func:`verify`)."""

    ok: bool
    reason: str
    min_clearance: np.ndarray   # (K,) min_t ||E(y(t)) - O_k|| - d_k (m)
    clearance: np.ndarray       # (T, K) ||E(y(t)) - O_k|| - d_k (m)
    table_clearance: float      # min_t tool height above the table (m)
    terminal_error: float       # max |y(T-1) - y_D(T-1)| (rad)
    limit_violation: float      # largest excursion beyond the joint limits (rad)
    velocity_violation: float   # largest excess over the velocity limit per sample (rad)
    body_clearance: float = np.inf        # min over t, spheres, objects (m), see body_check
    body_table_clearance: float = np.inf  # min over t and spheres of the gap to the table (m)
    body_clearances: np.ndarray = None    # (T, K) min over spheres of ||c_s - O_k|| - r_s - b_k


@dataclass(frozen=True)
class AdaptationResult:
    """Output of :func:`adapt`.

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
        True only if the trajectory passed :func:`verify` and status is 'converged' or
        'iteration_limit'.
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
    body_clearance : float
        Whole arm: ``min ||c_s(y(t)) - O_k|| - r_s - body_k`` over time, collision spheres and
        obstacles (m; negative: a link enters an object's body; inf without obstacles).
        Reported whether or not ``whole_arm`` constrained it.
    body_table_clearance : float
        Lowest collision sphere's height above the table surface (m, its bottom).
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

    @property
    def mean_step_time(self):
        """Return the mean wall-clock seconds per window solve."""
        return float(np.mean(self.step_times)) if self.step_times.size else 0.0


# ---------------------------------------------------------------------- problem data
class _Problem:
    """Everything fixed during one adapt() call, shared by the window solvers."""

    def __init__(self, y_D, var_D, scene, weights, kin, config):
        self.y_D = y_D
        # the terminal target inside the limits (a ProMP end may overshoot them by ~1e-7)
        self.goal = kin.clip(y_D[-1])
        self.T = y_D.shape[0]
        self.kin = kin
        self.config = config
        self.scene = scene
        self.weights = weights
        self.tool_D = kin.fk(y_D)
        self.w_diag = weights.w_D * imitation_scale(var_D)       # (T, 7)
        self.w_C = float(weights.w_C)
        self.model = response_model(scene, weights)
        self.centers, self.radii = scene.obstacle_arrays()
        self.K = self.centers.shape[0]
        self.clear_min = self.radii + config.obstacle_margin     # (K,)
        self.height_min = scene.table.surface_height + config.table_margin
        # whole arm: centre distances (K, S) and heights (S,) every collision sphere must keep
        self.whole_arm = bool(config.whole_arm and kin.n_spheres)
        self.body_clear = (scene.body_radii()[:, None] + kin.sphere_radii[None, :]
                           + config.body_margin)
        self.body_height = (scene.table.surface_height + config.body_table_margin
                            + kin.sphere_radii)
        # the spheres of one joint frame are one rigid body: per object, only its nearest
        # sphere enters a QP (the rows of several would be linearly dependent)
        frames = kin._sphere_frame
        groups = np.unique(frames)
        members = [np.flatnonzero(frames == f) for f in groups]
        width = max((m.size for m in members), default=0)
        self.body_groups = np.full((groups.size, width), kin.n_spheres)   # padded: a +inf gap
        for g, m in enumerate(members):
            self.body_groups[g, :m.size] = m
        self.lower, self.upper = kin.lower, kin.upper
        longest = self.T * 7   # limits tiled over a window's flattened samples
        self.lower_flat = np.resize(kin.lower, longest)
        self.upper_flat = np.resize(kin.upper, longest)
        dt = config.duration / (self.T - 1)
        self.max_step = (config.velocity_scale * kin.velocity_limits * dt
                         if config.velocity_limits else None)
        if self.max_step is not None:
            self.max_step_flat = np.resize(self.max_step, longest)
        # zero-action rollout of the deviation state: y' - y_D' = C A C^-1 (y - y_D)
        self.rollout = config.C @ config.A @ np.linalg.inv(config.C)

    def guess_next(self, y_prev, t):
        """Return the zero-action rollout sample at time t from y_prev = y(t-1), kept feasible."""
        guess = self.y_D[t] + self.rollout @ (y_prev - self.y_D[t - 1])
        if self.max_step is not None:
            guess = np.minimum(np.maximum(guess, y_prev - self.max_step),
                               y_prev + self.max_step)   # np.clip, without its overhead
        return np.minimum(np.maximum(guess, self.lower), self.upper)

    # ------------------------------------------------------------------ window objective
    def violation(self, tool, dist=None):
        """Return obstacle (K, L) and table (L,) violations (m, >= 0) of tool points (L, 3).

        ``dist`` (K, L), the tool points' distances to the obstacle centres, if known.
        """
        if dist is None:
            diff = tool[None, :, :] - self.centers[:, None, :]
            dist = np.sqrt(np.einsum('kta,kta->kt', diff, diff))
        obstacle = np.maximum(0.0, self.clear_min[:, None] - dist)
        table = np.maximum(0.0, self.height_min - tool[:, 2])
        return obstacle, table

    def sample_terms(self, first, Y, y_fixed, tool, jac, dist=None, body=None):
        """Return the per-sample terms of samples ``first, first + 1, ...`` (n of them).

        ``Y`` (n, 7), ``tool`` (n, 3), ``jac`` (n, 3, 7), ``dist`` (K, n) if known, ``body``
        (n,) the samples' whole-arm violation (m, see :func:`_body_violation`) if checked;
        ``y_fixed`` is the sample before ``first``. Every term is a sum over samples
        (smoothness: of the step into each sample), so a window evaluated together with the
        rollout sample after it also gives, shifted by one, most of the next window's
        evaluation (see :func:`_window_evaluation`).
        """
        span = slice(first, first + Y.shape[0])
        dev = Y - self.y_D[span]
        w_dev = self.w_diag[span] * dev
        cost = np.einsum('ti,ti->t', w_dev, dev)
        grad = 2.0 * w_dev
        steps = np.empty_like(Y)
        steps[0] = Y[0] - y_fixed
        np.subtract(Y[1:], Y[:-1], out=steps[1:])
        cost += self.w_C * np.einsum('ti,ti->t', steps, steps)
        hess = None
        if self.model.active:
            c_e, g_e, hess = self.model.evaluate(tool, self.tool_D[span])
            cost += c_e
            grad += np.einsum('ta,tai->ti', g_e, jac)
        obstacle, table = self.violation(tool, dist)
        violation = obstacle.sum(axis=0) + table
        if body is not None:
            violation = violation + body
        return _SampleTerms(cost, grad, hess, violation, steps)

    def merit(self, times, lin, y_fixed, mu, terminal):
        """Return (l1 merit, cost F, total violation in m) of a window iterate ``lin``."""
        cost, _, _, violation, _ = _evaluation(self, lin, times, y_fixed)
        merit = cost + mu * violation
        if terminal:
            merit += self.config.terminal_penalty * float(np.abs(lin.Y[-1] - self.goal).sum())
        return merit, cost, violation


# ---------------------------------------------------------------------- QP structure
class _WindowQP:
    """One OSQP solver for windows of L samples; the sparsity pattern is fixed at setup.

    Variables ``x = [dY (7L), s_obs (K L), s_tab (L), s_body (M L), e (7, terminal windows
    only)]``. Rows: trust-region/limit box on dY (7L), velocity differences (7L, optional),
    linearised obstacles (K L), linearised table (L), body rows (M L, whole-arm windows only:
    M slots per sample, see :func:`_body_slots`), slacks >= 0 (K L + L + M L), terminal (14,
    optional). ``body`` windows carry the body rows; the others are exactly the tool-only QP.
    """

    def __init__(self, problem, L, terminal, body=False):
        self.L, self.terminal = L, terminal
        self.problem = problem
        config = problem.config
        K = problem.K
        self.body_slots = config.body_rows if body else 0
        self.n_y = 7 * L
        self.n_b = self.body_slots * L
        self.n_s = K * L + L + self.n_b
        self.n = self.n_y + self.n_s + (7 if terminal else 0)
        # dense 7x7 blocks carry the response model and the obstacle curvature terms
        self.dense_blocks = problem.model.active or problem.K > 0
        key = (L, terminal, K, bool(config.velocity_limits), self.dense_blocks,
               self.body_slots)
        if key not in _PATTERNS:   # index arrays only: the same for every adapt() call
            before = set(vars(self))
            self._build_P()
            self._build_A(K, config.velocity_limits)
            self._banded_indices()
            pattern = {name: vars(self)[name] for name in set(vars(self)) - before}
            for value in pattern.values():
                if isinstance(value, np.ndarray):
                    value.setflags(write=False)   # shared by later solvers
            _PATTERNS[key] = pattern
        vars(self).update(_PATTERNS[key])
        self._p_values = np.zeros(49 * L + 1)
        self._a_values = np.empty(self._first_body + 7 * self.n_b)
        self._a_values[0], self._a_values[1] = 1.0, -1.0
        # the active-set rounds work on dense rows: for MPC windows, not the whole trajectory
        self._a_dense = None
        if config.mode == 'mpc' and config.active_set_rounds:
            self._a_dense = np.zeros((self.row_slack + (7 if terminal else 0), self.n_y))
        if terminal and self._a_dense is not None:   # the equalities dY(L-1) = target
            self._a_dense[self.row_slack:, self.n_y - 7:] = np.eye(7)
            self._last_sample_rows = np.concatenate([
                np.arange(self.n_y - 7, self.n_y),
                self.row_obstacle + L * np.arange(K + 1) + L - 1,   # obstacles, then table
                self.row_body + self.body_slots * (L - 1) + np.arange(self.body_slots)])
        self._band = np.zeros((8, self.n_y))
        if self.body_slots and self._a_dense is not None:   # the sample of each dense row
            sample = np.full(self._a_dense.shape[0], L - 1)
            sample[:self.n_y] = np.arange(self.n_y) // 7
            if problem.max_step is not None:
                sample[self.row_velocity:self.row_velocity + self.n_y] = np.arange(self.n_y) // 7
            sample[self.row_obstacle:self.row_body] = np.arange(self.row_body
                                                                - self.row_obstacle) % L
            sample[self.row_body:self.row_slack] = np.arange(self.n_b) // self.body_slots
            self._row_sample = sample
        # the smoothness term's diagonal, and a writable view of the blocks' diagonals
        self._smooth_diag = np.full((L, 1), 4.0 * problem.w_C)
        self._smooth_diag[-1] = 2.0 * problem.w_C
        self._diag_view = np.einsum('tii->ti', self._p_values[:49 * L].reshape(L, 7, 7))
        self.solver = None   # set up on the first QP the active-set rounds leave to OSQP
        self.q = np.zeros(self.n)
        self.l_vec = np.full(self.m, -np.inf)
        self.u_vec = np.full(self.m, np.inf)
        self.q[self.n_y:self.n_y + self.n_s] = config.penalty
        if terminal:
            self.q[self.n_y + self.n_s:] = config.terminal_penalty
        self.l_vec[self.row_slack:self.row_slack + self.n_s] = 0.0
        self.penalty_used = config.penalty
        self._chol = None

    def _setup_solver(self):
        """Create the OSQP solver with this window's fixed sparsity pattern."""
        config = self.problem.config
        P = sp.csc_matrix((self._p_dummy, self._p_indices, self._p_indptr),
                          shape=(self.n, self.n))
        A = sp.csc_matrix((np.ones(self._a_perm.size), self._a_indices, self._a_indptr),
                          shape=(self.m, self.n))
        self.solver = osqp.OSQP()
        self.solver.setup(P, np.zeros(self.n), A, np.full(self.m, -np.inf),
                          np.full(self.m, np.inf), verbose=False, eps_abs=config.eps_abs,
                          eps_rel=config.eps_rel, max_iter=config.osqp_max_iter,
                          polishing=config.polish, polish_refine_iter=5, warm_starting=True,
                          adaptive_rho=True, adaptive_rho_interval=25, check_termination=10,
                          scaling=config.osqp_scaling)

    def cold_start(self):
        """Return a primal/dual warm start for a window without a previous solution.

        The duals are those of the optimum with every slack and terminal error at zero:
        ``-mu`` on the slack rows and ``+-terminal_penalty / 2`` on the terminal pair.
        """
        y = np.zeros(self.m)
        y[self.row_slack:self.row_slack + self.n_s] = -self.penalty_used
        if self.terminal:
            half = 0.5 * self.problem.config.terminal_penalty
            y[self.row_terminal:self.row_terminal + 7] = half
            y[self.row_terminal + 7:self.row_terminal + 14] = -half
        return np.zeros(self.n), y

    def time_blocks(self):
        """Return {name: (first row, rows, rows per sample)} of the row blocks by sample."""
        L, K, m = self.L, self.problem.K, self.body_slots
        blocks = {'box': (0, 7 * L, 7)}
        if self.problem.max_step is not None:
            blocks['velocity'] = (self.row_velocity, 7 * L, 7)
        blocks.update({f'obstacle {k}': (self.row_obstacle + k * L, L, 1) for k in range(K)})
        blocks['table'] = (self.row_table, L, 1)
        blocks.update({f'slack {k}': (self.row_slack + k * L, L, 1) for k in range(K + 1)})
        if m:
            blocks['body'] = (self.row_body, m * L, m)
            blocks['slack body'] = (self.row_slack + (K + 1) * L, m * L, m)
        return blocks

    # ---------------------------------------------------------------- patterns
    @staticmethod
    def _pattern(rows, cols, sources, shape):
        """Return CSC (indptr, indices, perm) with data = values[perm] for the triplets."""
        coo = sp.coo_matrix((np.asarray(sources, float) + 1.0, (rows, cols)), shape=shape)
        csc = coo.tocsc()
        csc.sort_indices()
        return csc.indptr.copy(), csc.indices.copy(), np.rint(csc.data).astype(int) - 1

    def _build_P(self):
        L = self.L
        rows, cols, src = [], [], []
        for j in range(L):
            for a in range(7):
                for b in range(a, 7):
                    if a == b or self.dense_blocks:
                        rows.append(7 * j + a)
                        cols.append(7 * j + b)
                        src.append(49 * j + 7 * a + b)
        for j in range(1, L):
            for a in range(7):
                rows.append(7 * (j - 1) + a)
                cols.append(7 * j + a)
                src.append(49 * L)
        self._p_indptr, self._p_indices, self._p_perm = self._pattern(
            rows, cols, src, (self.n, self.n))
        # a diagonally dominant stand-in so that setup sees a PSD matrix with this pattern
        diag = self._p_indices == np.repeat(np.arange(self.n), np.diff(self._p_indptr))
        self._p_dummy = np.where(diag, 1.0, 1e-3)

    def _build_A(self, K, velocity):
        L, n_y = self.L, self.n_y
        rows, cols, src = [], [], []
        one, minus_one, first_obs = 0, 1, 2
        first_tab = first_obs + 7 * K * L
        first_body = first_tab + 7 * L
        m = self.body_slots
        row = 0
        for i in range(n_y):                               # box on dY
            rows.append(row + i)
            cols.append(i)
            src.append(one)
        row += n_y
        self.row_velocity = row
        if velocity:
            for j in range(L):
                for a in range(7):
                    rows.append(row + 7 * j + a)
                    cols.append(7 * j + a)
                    src.append(one)
                    if j > 0:
                        rows.append(row + 7 * j + a)
                        cols.append(7 * (j - 1) + a)
                        src.append(minus_one)
            row += n_y
        self.row_obstacle = row
        for k in range(K):
            for j in range(L):
                for a in range(7):
                    rows.append(row + k * L + j)
                    cols.append(7 * j + a)
                    src.append(first_obs + 7 * (k * L + j) + a)
                rows.append(row + k * L + j)
                cols.append(n_y + k * L + j)
                src.append(one)
        row += K * L
        self.row_table = row
        for j in range(L):
            for a in range(7):
                rows.append(row + j)
                cols.append(7 * j + a)
                src.append(first_tab + 7 * j + a)
            rows.append(row + j)
            cols.append(n_y + K * L + j)
            src.append(one)
        row += L
        self.row_body = row
        for j in range(L):   # M body rows per sample, each with its slack
            for i in range(m):
                for a in range(7):
                    rows.append(row + m * j + i)
                    cols.append(7 * j + a)
                    src.append(first_body + 7 * (m * j + i) + a)
                rows.append(row + m * j + i)
                cols.append(n_y + K * L + L + m * j + i)
                src.append(one)
        row += m * L
        self.row_slack = row
        for i in range(self.n_s):
            rows.append(row + i)
            cols.append(n_y + i)
            src.append(one)
        row += self.n_s
        self.row_terminal = row
        if self.terminal:
            e_col = n_y + self.n_s
            for a in range(7):
                for r, sign in ((row + a, minus_one), (row + 7 + a, one)):
                    rows.append(r)
                    cols.append(7 * (L - 1) + a)
                    src.append(one)
                    rows.append(r)
                    cols.append(e_col + a)
                    src.append(sign)
            row += 14
        self.m = row
        self._a_indptr, self._a_indices, self._a_perm = self._pattern(
            rows, cols, src, (self.m, self.n))
        # the dY columns of A as a dense (rows before the slack rows, 7L) buffer, for the
        # active-set solve: entries outside the pattern stay zero
        cols = np.repeat(np.arange(self.n), np.diff(self._a_indptr))
        on_dy = (cols < n_y) & (self._a_indices < self.row_slack)
        self._dense_dst = self._a_indices[on_dy] * n_y + cols[on_dy]
        self._dense_src = self._a_perm[on_dy]
        self._first_obs, self._first_tab, self._first_body = first_obs, first_tab, first_body

    # ---------------------------------------------------------------- one QP
    def _banded_indices(self):
        """Index arrays mapping the Hessian blocks into LAPACK upper band storage (u = 7)."""
        a_idx, b_idx = np.triu_indices(7)
        j = np.arange(self.L)[:, None]
        band_rows = np.broadcast_to(7 + a_idx - b_idx, (self.L, a_idx.size))
        band_cols = 7 * j + b_idx
        # flat gather/scatter indices: block upper triangles, then the smoothness coupling
        # (band row 0, from the sample before), the last entry of the P values
        self._band_dst = np.concatenate([(band_rows * self.n_y + band_cols).ravel(),
                                         np.arange(7, self.n_y)])
        self._band_src = np.concatenate([(49 * j + 7 * a_idx + b_idx).ravel(),
                                         np.full(self.n_y - 7, 49 * self.L)])

    def assemble(self, lin, radius, mu, y_fixed, times, duals=None):
        """Fill the QP data (objective model, linearised constraints) at ``lin``.

        ``duals`` (OSQP layout, e.g. the previous QP's) add the obstacle constraints'
        curvature to the model, see :meth:`_obstacle_curvature`.
        """
        p = self.problem
        L, K, n_y = self.L, p.K, self.n_y
        Y = lin.Y
        self._chol = None   # the model changes: its factor is recomputed on demand
        blocks = self._p_values[:49 * L].reshape(L, 7, 7)
        grad, h_e = _derivatives(p, lin, times, y_fixed)
        if h_e is not None:  # Gauss-Newton: J^T [H_E]_+ J, task-space curvature made convex
            if lin.gauss_newton is None:  # the same iterate is re-assembled after rejections
                vals, vecs = np.linalg.eigh(h_e)
                # batched matmuls: several times faster than the equivalent 3-operand einsums
                h_psd = (vecs * np.maximum(vals, 0.0)[:, None, :]) @ vecs.transpose(0, 2, 1)
                jac_t = lin.jac.transpose(0, 2, 1)
                lin.gauss_newton = jac_t @ (h_psd @ lin.jac)
            blocks[:] = lin.gauss_newton
        else:
            blocks[:] = 0.0
        self._diag_view += 2.0 * p.w_diag[times[0]:times[-1] + 1] + self._smooth_diag
        self._p_values[-1] = -2.0 * p.w_C
        self._grad = grad
        self.q[:n_y] = grad.ravel()
        self.q[n_y:n_y + self.n_s] = mu
        self.penalty_used = mu
        self.l_vec[:n_y] = np.maximum(p.lower - Y, -radius).ravel()
        self.u_vec[:n_y] = np.minimum(p.upper - Y, radius).ravel()
        if p.max_step is not None:
            steps = _evaluation(p, lin, times, y_fixed)[4]
            r = self.row_velocity
            self.l_vec[r:r + n_y] = (-p.max_step - steps).ravel()
            self.u_vec[r:r + n_y] = (p.max_step - steps).ravel()
        if K:
            dist, rows = _obstacle_rows(p, lin)
            if dist.min() < 1e-9:   # a tool point on a centre: push it up
                diff = lin.tool[None, :, :] - p.centers[:, None, :]       # (K, L, 3)
                normal = diff / np.maximum(dist, 1e-9)[:, :, None]
                normal[dist < 1e-9] = (0.0, 0.0, 1.0)
                rows = np.einsum('kta,tai->kti', normal, lin.jac)
            self._a_values[self._first_obs:self._first_tab] = rows.ravel()
            r = self.row_obstacle
            self.l_vec[r:r + K * L] = (p.clear_min[:, None] - dist).ravel()
            if duals is not None:
                blocks += self._obstacle_curvature(lin, rows, dist, duals[r:r + K * L],
                                                   times)
        self._a_values[self._first_tab:self._first_body] = lin.jac[:, 2, :].ravel()
        r = self.row_table
        self.l_vec[r:r + L] = p.height_min - lin.tool[:, 2]
        if self.body_slots:
            slots = _body_slots(p, lin)
            self._a_values[self._first_body:] = slots.rows.ravel()
            r = self.row_body
            self.l_vec[r:r + self.n_b] = slots.lower.ravel()
        if self.terminal:
            target = p.goal - Y[-1]
            r = self.row_terminal
            self.u_vec[r:r + 7] = target
            self.l_vec[r + 7:r + 14] = target
        if (self.l_vec > self.u_vec).any():
            raise RuntimeError('QP bounds inconsistent (l > u); the iterate left the limits')

    def _obstacle_curvature(self, lin, rows, dist, obstacle_duals, times):
        """Return the Lagrangian curvature of the active obstacle constraints, (L, 7, 7).

        With OSQP's sign convention an active lower bound has a dual y <= 0, and the
        Lagrangian ``F + sum y c`` gains ``y J^T (I - n n^T) J / ||r||`` per obstacle (the
        sphere's curvature; FK curvature is left out, Gauss-Newton style). Without this term
        SQP creeps along the sphere with linear convergence. The term is negative
        semidefinite, so its norm is capped at 90 % of the sample's smallest imitation
        curvature ``2 w_D exp(-sigma^2)``, which keeps every diagonal block, and so the model,
        positive definite.
        """
        L = self.L
        if not (obstacle_duals < 0.0).any():   # no active obstacle row: no curvature
            return 0.0
        weight = np.minimum(obstacle_duals.reshape(-1, L), 0.0) / np.maximum(dist, 1e-9)
        jtj = lin.jac.transpose(0, 2, 1) @ lin.jac
        weighted = (weight[:, :, None] * rows).transpose(1, 2, 0)           # (L, 7, K)
        curv = (weight.sum(axis=0)[:, None, None] * jtj
                - weighted @ rows.transpose(1, 0, 2))
        norm = np.abs(np.einsum('kt->t', weight)) * np.einsum('tii->t', jtj)  # >= ||curv||_2
        floor = 0.9 * 2.0 * self.problem.w_diag[times].min(axis=1)
        scale = np.minimum(1.0, floor / np.maximum(norm, 1e-300))
        return curv * scale[:, None, None]

    def factor(self):
        """Return the banded Cholesky factor of the model's dY block of P (cached), or None."""
        if self._chol is None:
            band = self._band   # every entry inside the matrix is rewritten; dpbtrf copies it
            band.reshape(-1)[self._band_dst] = self._p_values[self._band_src]
            chol, info = dpbtrf(band)
            self._chol = chol if info == 0 else False
        return self._chol if self._chol is not False else None

    def active_set(self, duals):
        """Solve the QP by a few active-set rounds on the model's KKT system, else None.

        The active set is guessed from ``duals`` (the previous QP's multipliers, shifted for a
        new window; none: the unconstrained minimiser). Each round solves the equality-
        constrained model (banded Cholesky of P, Schur complement on the active rows), drops
        rows with a multiplier of the wrong sign and adds the violated ones. A point that
        satisfies every row with multipliers of the right sign (and below the slack penalty,
        so zero slacks are optimal) satisfies the KKT conditions of the convex QP: it is the
        QP's solution, found without OSQP. A terminal window keeps its terminal equalities
        active (zero terminal slack). Windows whose active set does not settle in
        ``active_set_rounds``, or whose optimum needs a slack, are left to OSQP.

        Returns
        -------
        (dY (n_y,), model value, duals (m,) in OSQP's layout) or None
        """
        if self._a_dense is None:
            return None
        rows_end = self.row_slack
        chol = self.factor()
        if chol is None:
            return None
        A = self._a_dense
        A.reshape(-1)[self._dense_dst] = self._a_values[self._dense_src]
        lo, hi = self.l_vec[:rows_end], self.u_vec[:rows_end]
        fixed = np.empty(0, dtype=int)
        if self.terminal:   # y(T-1) = y_D(T-1): 7 equality rows after the others, kept active
            target = self.u_vec[self.row_terminal:self.row_terminal + 7]
            lo, hi = np.concatenate([lo, target]), np.concatenate([hi, target])
            fixed = np.arange(rows_end, rows_end + 7)
        grad = self._grad.reshape(-1)
        dy_free = dpbtrs(chol, -grad)[0]
        active = fixed if duals is None else np.concatenate([fixed,
                                                             np.flatnonzero(duals[:rows_end])])
        upper = np.zeros(active.size, dtype=bool)
        if duals is not None:
            upper[fixed.size:] = duals[active[fixed.size:]] > 0.0
        finite = np.isfinite(np.where(upper, hi[active], lo[active]))
        active, upper = active[finite], upper[finite]
        low_ok, high_ok = lo - _PRIMAL_TOL, hi + _PRIMAL_TOL
        if self.terminal:
            # rows on the last sample alone (box, obstacles, table) are implied by the
            # equalities (the goal was checked feasible) and would make them dependent
            implied = np.isin(active, self._last_sample_rows)
            active, upper = active[~implied], upper[~implied]
            low_ok[self._last_sample_rows] = -np.inf
            high_ok[self._last_sample_rows] = np.inf
        for _ in range(self.problem.config.active_set_rounds):
            if active.size:
                rows = A[active]
                bound = np.where(upper, hi[active], lo[active])
                # P = U^T U: the Schur complement A_S P^-1 A_S^T is W^T W, W = U^-T A_S^T
                half = dtbtrs(chol, rows.T, trans='T')[0]
                schur = half.T @ half
                factor, info = dpotrf(schur)
                pivots = factor.diagonal()
                weak = (pivots * pivots < 1e-12 * schur.diagonal()) if info == 0 else None
                if info != 0 or weak.any():
                    if not self.body_slots:
                        return None   # (nearly) dependent active rows: leave them to OSQP
                    # whole arm: a body row may be implied by limit rows on its sample (a
                    # trust region binding every joint): drop the physical row on the
                    # dependent row's sample (else the dependent row) and go on
                    drop = info - 1 if info != 0 else int(np.flatnonzero(weak)[0])
                    if drop < fixed.size:
                        return None
                    same = ((self._row_sample[active] == self._row_sample[active[drop]])
                            & (active >= self.row_obstacle))
                    same[:fixed.size] = False
                    same[drop] = False
                    if same.any():
                        drop = int(np.flatnonzero(same)[0])
                    keep = np.arange(active.size) != drop
                    active, upper = active[keep], upper[keep]
                    continue
                mult = dpotrs(factor, rows @ dy_free - bound)[0]
                dy = dy_free - dtbtrs(chol, half @ mult)[0]             # P^-1 A_S^T mult
                wrong = np.where(upper, mult < -_DUAL_TOL, mult > _DUAL_TOL)
                wrong[:fixed.size] = False   # equality rows: either sign
            else:
                dy, mult, bound, wrong = dy_free, np.empty(0), np.empty(0), np.empty(0, bool)
            values = A @ dy
            low, high = values < low_ok, values > high_ok
            violated = low | high
            violated[active] = False
            if not violated.any() and not wrong.any():
                return self._active_set_solution(dy, grad, active, mult, bound, fixed.size)
            keep = ~wrong
            # add violated obstacle and table rows first: adding every violated row at once
            # also adds limit rows that the physical constraints then make redundant
            physical = violated[self.row_obstacle:]
            if physical.any():
                added = self.row_obstacle + np.flatnonzero(physical)
            else:
                added = np.flatnonzero(violated)
            active = np.concatenate([active[keep], added])
            upper = np.concatenate([upper[keep], high[added]])
        return None

    def _active_set_solution(self, dy, grad, active, mult, bound, n_fixed):
        """Return (dY, model value, OSQP-layout duals) of a KKT point, or None if a slack pays.

        The first ``n_fixed`` active rows are the terminal equalities: their multiplier nu
        splits into the pair ``|dY - target| <= e`` as ``((nu + p) / 2, (nu - p) / 2)``, p
        the terminal penalty; ``e = 0`` is optimal only while ``|nu| <= p``.
        """
        mu = self.penalty_used
        duals = np.zeros(self.m)
        duals[active[n_fixed:]] = mult[n_fixed:]
        first, slack = self.row_obstacle, self.row_slack
        slackable = duals[first:slack]
        if (slackable < -mu).any():
            return None   # a slack would be cheaper than the constraint: OSQP decides
        duals[slack:slack + self.n_s] = -mu - slackable
        if n_fixed:
            nu, penalty = mult[:n_fixed], self.problem.config.terminal_penalty
            if (abs(nu) > penalty).any():
                return None   # missing the goal would pay: OSQP decides
            r = self.row_terminal
            duals[r:r + 7] = 0.5 * (nu + penalty)
            duals[r + 7:r + 14] = 0.5 * (nu - penalty)
        value = 0.5 * (float(grad @ dy) - float(mult @ bound))   # using P dY = -g - A_S^T y
        return dy, value, duals

    def solve(self, lin, radius, mu, y_fixed, times, warm):
        """Solve the QP at ``lin``; return (dY (L, 7) or None, model value, info, solution).

        ``info`` has ``iter`` and ``status``; ``solution`` is (x, duals) in OSQP's layout.
        """
        self.assemble(lin, radius, mu, y_fixed, times, None if warm is None else warm[1])
        n_y = self.n_y
        exact = self.active_set(None if warm is None else warm[1])
        if exact is not None:
            dy, value, duals = exact
            x = np.zeros(self.n)
            x[:n_y] = dy
            return dy.reshape(self.L, 7), value, _ACTIVE_SET, (x, duals)
        if self.solver is None:
            self._setup_solver()
        self.solver.update(q=self.q, l=self.l_vec, u=self.u_vec,
                           Px=self._p_values[self._p_perm], Ax=self._a_values[self._a_perm])
        if warm is not None:
            self.solver.warm_start(x=warm[0], y=warm[1])
        result = self.solver.solve(raise_error=False)
        info = result.info
        if self.problem.config.polish and info.status_polish != 1:
            result = self._solve_tight()
            info = result.info
        if info.status_val != _SOLVED:
            return None, None, info, None
        x = result.x
        return x[:n_y].reshape(self.L, 7), float(info.obj_val), info, (x.copy(), result.y.copy())

    def _solve_tight(self):
        """Re-solve the current QP to ``eps_fallback`` (polishing failed or was skipped)."""
        config = self.problem.config
        eps = config.body_eps_fallback if self.body_slots else config.eps_fallback
        self.solver.update_settings(eps_abs=eps, eps_rel=eps)
        try:
            return self.solver.solve(raise_error=False)
        finally:
            self.solver.update_settings(eps_abs=config.eps_abs, eps_rel=config.eps_rel)

    def residual(self, candidate, duals, times, y_fixed):
        """Return grad_Y of the Lagrangian (L, 7) at ``candidate`` with the QP's multipliers.

        The QP is stationary for its model; re-evaluating the true gradient and the nonlinear
        constraint gradients at the new iterate with the same multipliers measures how far
        the new iterate is from a KKT point of the true window problem.
        """
        p = self.problem
        L, K, n_y = self.L, p.K, self.n_y
        grad = _derivatives(p, candidate, times, y_fixed)[0] + duals[:n_y].reshape(L, 7)
        if p.max_step is not None:
            r = self.row_velocity
            vel = duals[r:r + n_y].reshape(L, 7)
            grad += vel
            grad[:-1] -= vel[1:]
        if K:
            rows = _obstacle_rows(p, candidate)[1]
            r = self.row_obstacle
            grad += np.einsum('kt,kti->ti', duals[r:r + K * L].reshape(K, L), rows)
        r = self.row_table
        grad += duals[r:r + L, None] * candidate.jac[:, 2, :]
        if self.terminal:
            r = self.row_terminal
            grad[-1] += duals[r:r + 7] + duals[r + 7:r + 14]
        return grad

    def confirms_optimum(self, candidate, duals, times, y_fixed, kkt_limit, gain_tol):
        """Return True if the accepted iterate ``candidate`` needs no confirming QP.

        Either the Lagrangian gradient (QP multipliers) is below ``kkt_limit``, or
        :meth:`next_gain_bound` is below ``_GAIN_MARGIN * gain_tol``. This saves the
        confirming QP of most windows whose model is not exact (the response terms are not
        quadratic).
        """
        if self.body_slots and duals[self.row_body:self.row_slack].any():
            return False   # active body rows: the residual below leaves them out
        residual = self.residual(candidate, duals, times, y_fixed)
        if float(abs(residual).max()) <= kkt_limit:
            return True
        gain = self.next_gain_bound(candidate, duals, times, y_fixed, residual)
        return gain is not None and gain <= _GAIN_MARGIN * gain_tol

    def next_gain_bound(self, candidate, duals, times, y_fixed, residual):
        """Return an upper bound on the next QP's model improvement at ``candidate``, or None.

        Weak duality: for multipliers ``duals`` of the right sign, the next QP's optimum is at
        least the dual value, so its improvement is at most ``0.5 r^T P^-1 r + sum_i y_i b_i``,
        r the Lagrangian gradient ``residual`` (L, 7) at ``candidate`` and b_i the active
        bound of row i there (slack rows add nothing: the slack multipliers absorb mu). P is
        the model just solved: exact where the model does not change with the iterate, a
        close stand-in otherwise, hence the margin in :meth:`confirms_optimum`. The trust
        region is left out, which only loosens the bound. None for terminal windows and for
        multipliers beyond the slack penalty.
        """
        first, slack = self.row_obstacle, self.row_slack
        if self.terminal or (duals[first:slack] < -self.penalty_used).any():
            return None
        chol = self.factor()
        if chol is None:
            return None
        r = residual.reshape(-1)
        gain = 0.5 * float(r @ dpbtrs(chol, r)[0])
        return gain + self._dual_bound_terms(candidate, duals, times, y_fixed)

    def _dual_bound_terms(self, candidate, duals, times, y_fixed):
        """Return sum_i y_i b_i over the rows before the slacks.

        b_i is row i's active bound at ``candidate`` in step coordinates (joint limits
        without the trust region).
        """
        p = self.problem
        n_y, L = self.n_y, self.L
        Y = candidate.Y.reshape(-1)
        box = duals[:n_y]
        total = float(box @ np.where(box > 0, p.upper_flat[:n_y] - Y, p.lower_flat[:n_y] - Y))
        if p.max_step is not None:
            r = self.row_velocity
            vel = duals[r:r + n_y]
            steps = _evaluation(p, candidate, times, y_fixed)[4]   # cached with the merit
            limit = p.max_step_flat[:n_y]
            total += float(vel @ (np.where(vel > 0, limit, -limit) - steps.reshape(-1)))
        if p.K:
            r = self.row_obstacle
            dist = _obstacle_distances(p, candidate)
            total += float(duals[r:r + p.K * L] @ (p.clear_min[:, None] - dist).reshape(-1))
        r = self.row_table
        total += float(duals[r:r + L] @ (p.height_min - candidate.tool[:, 2]))
        return total


@dataclass
class _SampleTerms:
    """Per-sample parts of the window objective of n samples (see ``sample_terms``)."""

    cost: np.ndarray        # (n,) imitation, smoothness (the step into the sample), response
    grad: np.ndarray        # (n, 7) their gradient
    hess: np.ndarray        # (n, 3, 3) task-space Hessians of the response terms, or None
    violation: np.ndarray   # (n,) obstacle and table violation (m)
    steps: np.ndarray       # (n, 7) Y(t) - Y(t-1)

    def shifted(self):
        """Return the terms without the first sample (views)."""
        return _SampleTerms(self.cost[1:], self.grad[1:],
                            None if self.hess is None else self.hess[1:],
                            self.violation[1:], self.steps[1:])


@dataclass
class _Linearisation:
    """A window iterate Y (L, 7) with FK data, maybe also of the rollout sample after it.

    ``tool_all`` (n, 3) and ``jac_all`` (n, 3, 7) cover the window's samples and, if
    ``next_y`` is set, the zero-action rollout sample after it (n = L or L + 1). Everything
    derived from them is cached over all n samples, so the next window (shifted by one
    sample) inherits it.
    """

    Y: np.ndarray
    tool_all: np.ndarray
    jac_all: np.ndarray
    next_y: np.ndarray = None
    terms: _SampleTerms = None         # cached per-sample objective terms (n samples)
    evaluation: tuple = None           # cached (F, dF/dY, task-space Hessians, violation, steps)
    gauss_newton: np.ndarray = None    # cached J^T [H_E]_+ J (L, 7, 7)
    obstacle_dist: np.ndarray = None   # cached distances to the obstacle centres (K, n)
    obstacle_rows: np.ndarray = None   # cached n^T J of the obstacle constraints (K, n, 7)
    chain: object = None               # whole arm: the ChainPass of the n samples
    body_gap: np.ndarray = None        # cached whole-arm gaps (n, K + 1, S), see _body_gaps
    body_slots: SimpleNamespace = None  # cached body rows of the window, see _body_slots

    @property
    def tool(self):
        """Tool points of the window's samples (L, 3)."""
        return self.tool_all[:self.Y.shape[0]]

    @property
    def jac(self):
        """Jacobians of the window's samples (L, 3, 7)."""
        return self.jac_all[:self.Y.shape[0]]


def _evaluation(problem, lin, times, y_fixed):
    """Return (F, dF/dY (L, 7), response Hessians or None, violation, steps) of ``lin``."""
    if lin.evaluation is None:
        if lin.terms is None:
            Y = lin.Y if lin.next_y is None else np.vstack([lin.Y, lin.next_y[None]])
            lin.terms = problem.sample_terms(times[0], Y, y_fixed, lin.tool_all, lin.jac_all,
                                             _all_distances(problem, lin),
                                             _body_violation(problem, lin))
        lin.evaluation = _window_evaluation(problem, lin.terms, lin.Y.shape[0])
    return lin.evaluation


def _window_evaluation(problem, terms, L):
    """Return the window tuple of ``_evaluation`` from the per-sample terms' first L."""
    steps = terms.steps[:L]
    cost = float(terms.cost[:L].sum())
    two_w_c = 2.0 * problem.w_C
    grad = terms.grad[:L] + two_w_c * steps
    grad[:-1] -= two_w_c * steps[1:]
    hess = None if terms.hess is None else terms.hess[:L]
    return cost, grad, hess, float(terms.violation[:L].sum()), steps


def _all_distances(problem, lin):
    """Return the distances (K, n) of all of ``lin``'s tool points to the centres, cached."""
    if lin.obstacle_dist is None:
        diff = lin.tool_all[None, :, :] - problem.centers[:, None, :]
        lin.obstacle_dist = np.sqrt(np.einsum('kta,kta->kt', diff, diff))
    return lin.obstacle_dist


def _obstacle_distances(problem, lin):
    """Return the distances (K, L) of the window's tool points to the obstacle centres."""
    return _all_distances(problem, lin)[:, :lin.Y.shape[0]]


def _obstacle_rows(problem, lin):
    """Return (distances (K, L), constraint rows n^T J (K, L, 7)) of ``lin``, cached.

    ``n = (E - O_k) / max(||E - O_k||, 1e-9)``; the QP replaces it on a centre.
    """
    dist = _all_distances(problem, lin)
    if lin.obstacle_rows is None:
        diff = lin.tool_all[None, :, :] - problem.centers[:, None, :]
        normal = diff / np.maximum(dist, 1e-9)[:, :, None]
        lin.obstacle_rows = np.einsum('kta,tai->kti', normal, lin.jac_all)
    L = lin.Y.shape[0]
    return dist[:, :L], lin.obstacle_rows[:, :L]


def _body_gaps(problem, lin):
    """Return the whole-arm gaps (n, K + 1, S) of ``lin``'s samples (m), cached.

    Entry (t, k, s): ``||c_s - O_k|| - (r_s + body_k + body_margin)`` for k < K and, last,
    the sphere's height above ``table + body_table_margin + r_s``; negative: violated.
    """
    if lin.body_gap is None:
        centres = lin.chain.centres                                   # (n, S, 3)
        gap = np.empty((centres.shape[0], problem.K + 1, centres.shape[1]))
        if problem.K:
            diff = centres[:, None, :, :] - problem.centers[None, :, None, :]
            gap[:, :-1] = np.sqrt(np.einsum('tksa,tksa->tks', diff, diff)) - problem.body_clear
        gap[:, -1] = centres[:, :, 2] - problem.body_height
        lin.body_gap = gap
    return lin.body_gap


def _body_violation(problem, lin):
    """Return the whole-arm violation (n,) of ``lin``'s samples (m), or None if unchecked."""
    if lin.chain is None:
        return None
    gap = _body_gaps(problem, lin)
    return np.maximum(-gap, 0.0).sum(axis=(1, 2))


def _body_near(problem, lin):
    """Return whether a sphere of the window iterate ``lin`` is near an object or the table."""
    gap = _body_gaps(problem, lin)[:lin.Y.shape[0]]
    return bool(gap.min() < problem.config.body_check_distance)


def _body_slots(problem, lin):
    """Return the body rows of the window iterate ``lin`` (its L samples), cached.

    Per sample, the ``body_rows`` sphere-object and sphere-table pairs with the smallest gaps
    below ``body_check_distance`` fill the sample's slots (in pair order, so that an unchanged
    set keeps its slots and the previous multipliers); other slots stay free (no
    coefficients, no lower bound). Only the ``_BODY_PER_GROUP`` nearest spheres of each
    rigid body (the spheres of one joint frame) per object are candidates: the rows of a
    rigid body's spheres against one object span at most three directions, so more would
    make the active rows dependent. A pair's row is the linearised gap,
    ``n^T J_s dY + s >= -gap`` (n: the unit vector from the centre, or up for the table).

    Returns
    -------
    SimpleNamespace
        ``rows`` (L, M, 7), ``lower`` (L, M), ``pairs`` (L, M) flat (object, sphere) indices
        or -1, ``any`` whether a slot is used.
    """
    if lin.body_slots is not None:
        return lin.body_slots
    config, L = problem.config, lin.Y.shape[0]
    m = config.body_rows
    S = problem.kin.n_spheres
    gap = _body_gaps(problem, lin)[:L]                                # (L, K + 1, S)
    padded = np.concatenate([gap, np.full(gap.shape[:2] + (1,), np.inf)], axis=2)
    grouped = padded[:, :, problem.body_groups]                       # (L, K + 1, G, width)
    per = min(_BODY_PER_GROUP, grouped.shape[3])
    if per < grouped.shape[3]:
        nearest = np.argpartition(grouped, per - 1, axis=3)[..., :per]
    else:
        nearest = np.broadcast_to(np.arange(per), grouped.shape)
    group_gap = np.take_along_axis(grouped, nearest, axis=3).reshape(L, -1)
    sphere = problem.body_groups[np.arange(problem.body_groups.shape[0])[:, None], nearest]
    count = group_gap.shape[1]
    if m < count:
        index = np.argpartition(group_gap, m - 1, axis=1)[:, :m]
        index.sort(axis=1)
    else:
        index = np.broadcast_to(np.arange(count), (L, count))
    chosen = np.take_along_axis(group_gap, index, axis=1)
    near = chosen < config.body_check_distance
    # flat (object, sphere) pair of each chosen candidate
    objects_of = np.repeat(np.arange(problem.K + 1), problem.body_groups.shape[0] * per)
    index = objects_of[index] * S + np.take_along_axis(sphere.reshape(L, -1), index, axis=1)
    rows = np.zeros((L, m, 7))
    lower = np.full((L, m), -np.inf)
    pairs = np.full((L, m), -1)
    if near.any():
        samples, slots = np.nonzero(near)
        pair = index[samples, slots]
        spheres = pair % problem.kin.n_spheres
        objects = pair // problem.kin.n_spheres
        jac = problem.kin.sphere_jacobians(lin.chain, samples, spheres)   # (P, 3, 7)
        normal = np.zeros((pair.size, 3))
        normal[:, 2] = 1.0
        on_object = objects < problem.K
        if on_object.any():
            diff = (lin.chain.centres[samples[on_object], spheres[on_object]]
                    - problem.centers[objects[on_object]])
            dist = np.linalg.norm(diff, axis=1)
            inside = dist > 1e-9   # a centre on the object's centre keeps "up"
            normal[np.flatnonzero(on_object)[inside]] = diff[inside] / dist[inside, None]
        rows[samples, slots] = np.einsum('pa,pai->pi', normal, jac)
        lower[samples, slots] = -chosen[samples, slots]
        pairs[samples, slots] = pair
    lin.body_slots = SimpleNamespace(rows=rows, lower=lower, pairs=pairs, any=bool(near.any()))
    return lin.body_slots


def _derivatives(problem, lin, times, y_fixed):
    """Return (dF/dY (L, 7), response Hessians (L, 3, 3) or None) of ``lin``, cached."""
    return _evaluation(problem, lin, times, y_fixed)[1:3]


#: Candidates per rigid body (the spheres of one joint frame) and object for a window's body
#: rows: the rows of one body's spheres against one object are nearly dependent beyond two.
_BODY_PER_GROUP = 2
#: The SLSQP reference's body constraints: the pairs closer than this (m) at a window's start.
_SLSQP_BODY_DISTANCE = 0.1
_ACTIVE_SET = SimpleNamespace(iter=0, status='solved by active-set rounds', status_val=None)
_PRIMAL_TOL = 1e-9   # row violation (rad or m) an active-set solution may have
_DUAL_TOL = 1e-10    # multiplier of the wrong sign taken as zero
# the duality bound uses the model just solved, not the one at the new iterate: only a
# quarter of the convergence tolerance is trusted to it (on the bench scenes, up to the
# whole tolerance gave the same rewards; 4x did not)
_GAIN_MARGIN = 0.25


def _linearise(problem, Y, next_time):
    """FK and Jacobians of Y (L, 7) and of the rollout sample at ``next_time`` in one call.

    With whole-arm constraints the same chain pass also places the collision spheres.
    """
    nxt = None if next_time is None else problem.guess_next(Y[-1], next_time)
    q = Y if nxt is None else np.vstack([Y, nxt[None]])
    if problem.whole_arm:
        chain = problem.kin.chain_pass(q)
        return _Linearisation(Y, chain.tool, chain.jac, nxt, chain=chain)
    tool, jac = problem.kin.fk_and_jacobian(q)
    return _Linearisation(Y, tool, jac, nxt)


@dataclass
class _WindowOutcome:
    lin: _Linearisation
    status: str            # 'converged' | 'iteration_limit' | 'infeasible' | 'time_limit'
    reason: str
    iterations: int
    qp_solves: int
    qp_iterations: int
    warm: tuple
    qp: object = None


def _sqp_window(problem, qp, times, y_fixed, lin, next_time, deadline, warm, body_qp=None):
    """Run the trust-region SQP on one window starting from ``lin``.

    ``body_qp`` (a callable returning the window's QP with body rows) is used from the first
    iterate with a sphere near an object or the table on; ``outcome.qp`` is the QP last used.
    """
    used = [qp]
    outcome = _sqp_iterations(problem, used, times, y_fixed, lin, next_time, deadline, warm,
                              body_qp)
    outcome.qp = used[0]
    return outcome


def _sqp_iterations(problem, used, times, y_fixed, lin, next_time, deadline, warm, body_qp):
    """Run the SQP of :func:`_sqp_window`; ``used[0]`` is the QP, replaced when it switches."""
    qp = used[0]
    config = problem.config
    mu = config.penalty
    radius = config.trust_region
    terminal = qp.terminal
    merit, cost, violation = problem.merit(times, lin, y_fixed, mu, terminal)
    gradient_scale = float(abs(_derivatives(problem, lin, times, y_fixed)[0]).max())
    solves = admm = 0
    for iteration in range(1, config.max_sqp_iterations + 1):
        if time.perf_counter() > deadline:
            return _WindowOutcome(lin, 'time_limit', 'time limit reached', iteration - 1,
                                  solves, admm, warm)
        if body_qp is not None and not qp.body_slots and _body_near(problem, lin):
            twin = body_qp()
            twin.penalty_used = qp.penalty_used
            warm = None if warm is None else _shift_warm(qp, twin, warm, 0)
            qp = used[0] = twin
        step, qp_value, info, solution = qp.solve(lin, radius, mu, y_fixed, times, warm)
        solves += 1
        admm += int(info.iter)
        if step is None:
            radius *= 0.25
            warm = None
            if radius < config.trust_region_min:
                return _WindowOutcome(lin, 'infeasible', f'QP solver status {info.status!r}',
                                      iteration, solves, admm, warm)
            continue
        warm = (np.zeros_like(solution[0]), solution[1])  # dY = 0: the iterate moved there
        predicted = merit - (cost + qp_value)
        tol = config.f_tol * max(1.0, abs(merit))
        step_size = float(abs(step).max())
        if predicted <= tol or step_size <= config.step_tol:
            if violation <= config.constraint_tol or mu >= config.penalty_max:
                return _finish(problem, lin, violation, iteration, solves, admm, warm)
            mu = min(10.0 * mu, config.penalty_max)
            merit, cost, violation = problem.merit(times, lin, y_fixed, mu, terminal)
            continue
        candidate = _linearise(problem, lin.Y + step, next_time)
        new_merit, new_cost, new_violation = problem.merit(times, candidate, y_fixed, mu,
                                                           terminal)
        actual = merit - new_merit
        ratio = actual / predicted
        if ratio >= config.accept_ratio:
            binding = step_size >= 0.99 * radius
            if ratio > 0.75 and binding:
                radius = min(2.0 * radius, config.trust_region_max)
            lin, merit, cost, violation = candidate, new_merit, new_cost, new_violation
            if (not binding and abs(actual - predicted) <= tol
                    and violation <= config.constraint_tol
                    and qp.confirms_optimum(candidate, solution[1], times, y_fixed,
                                            config.kkt_tol * max(1.0, gradient_scale), tol)):
                return _finish(problem, lin, violation, iteration, solves, admm, warm)
        else:
            radius *= 0.25
            if radius < config.trust_region_min:
                if violation <= config.constraint_tol:
                    return _finish(problem, lin, violation, iteration, solves, admm, warm)
                return _WindowOutcome(lin, 'infeasible', 'trust region collapsed with the '
                                      'constraints still violated', iteration, solves, admm,
                                      warm)
    status = 'iteration_limit'
    reason = f'SQP iteration limit ({config.max_sqp_iterations}) reached'
    return _WindowOutcome(lin, status, reason, config.max_sqp_iterations, solves, admm, warm)


def _finish(problem, lin, violation, iterations, solves, admm, warm):
    if violation > problem.config.constraint_tol:
        return _WindowOutcome(lin, 'infeasible', f'constraints violated by {violation:.3g} m '
                              'at the largest penalty', iterations, solves, admm, warm)
    return _WindowOutcome(lin, 'converged', '', iterations, solves, admm, warm)


def _shift_warm(qp_from, qp_to, warm, shift):
    """Shift an OSQP primal/dual solution by ``shift`` samples into ``qp_to``'s layout.

    Without a usable previous solution the duals start at their value for inactive
    constraints: ``-mu`` on the slack rows (the slack cost), zero elsewhere. Row blocks
    ``qp_from`` lacks (the body rows of a whole-arm window) start inactive.
    """
    if warm is None or qp_from.L != qp_to.L or qp_from.terminal != qp_to.terminal:
        return qp_to.cold_start()
    x, y = warm
    y_new = np.zeros(qp_to.m)
    y_new[qp_to.row_slack:qp_to.row_slack + qp_to.n_s] = -qp_to.penalty_used
    source = qp_from.time_blocks()
    for name, (start, length, width) in qp_to.time_blocks().items():
        if name not in source:
            continue
        first = source[name][0]
        cut = shift * width
        y_new[start:start + length - cut] = y[first + cut:first + length]
    if qp_to.terminal:
        y_new[qp_to.row_terminal:] = y[qp_from.row_terminal:]
    return np.zeros(qp_to.n), y_new  # dY = 0: the shifted iterate is the previous solution


# ---------------------------------------------------------------------- verification
def verify(trajectory, y_D, scene, kin, config=None, times=None):
    """Check a trajectory with exact FK against every constraint of the adaptation problem.

    Parameters
    ----------
    trajectory, y_D : array_like, shape (T, 7)
    scene : Scene
    kin : ArmKinematics
    config : AdaptationConfig, optional
        Tolerances, velocity limits and duration.
    times : array_like, shape (T,), optional
        The times (s) the trajectory will actually be executed at. When given, the velocity
        limits are checked segment by segment on these times (whatever
        ``config.velocity_limits`` and ``config.duration`` say), so unevenly spaced times
        cannot hide a fast segment; they must be finite and strictly increasing.

    Returns
    -------
    Verification
    """
    config = config or AdaptationConfig()
    y = check_trajectory(trajectory, 'trajectory')
    y_D = check_trajectory(y_D, 'y_D', y.shape[0])
    steps = _segment_times(times, y.shape[0]) if times is not None else None
    tool = kin.fk(y)
    centers, radii = scene.obstacle_arrays()
    clearance = (np.linalg.norm(tool[:, None, :] - centers[None], axis=2) - radii[None])
    min_clearance = clearance.min(axis=0) if clearance.size else np.zeros(0)
    table = float(np.min(tool[:, 2] - scene.table.surface_height))
    terminal = float(np.max(np.abs(y[-1] - y_D[-1])))
    limit = float(max(np.max(kin.lower - y), np.max(y - kin.upper), 0.0))
    velocity = 0.0
    if steps is not None:  # the real times: one allowance per segment
        allowed = config.velocity_scale * kin.velocity_limits * steps[:, None]
        velocity = float(max(np.max(np.abs(np.diff(y, axis=0)) - allowed, initial=0.0), 0.0))
    elif config.velocity_limits:
        dt = config.duration / (y.shape[0] - 1)
        allowed = config.velocity_scale * kin.velocity_limits * dt
        velocity = float(max(np.max(np.abs(np.diff(y, axis=0)) - allowed), 0.0))
    problems = []
    if np.any(np.abs(y[0] - y_D[0]) > 1e-12):
        problems.append('the trajectory does not start at y_D(0)')
    for k in np.flatnonzero(min_clearance < -config.clearance_tol):
        t = int(np.argmin(clearance[:, k]))
        problems.append(f'obstacle {k} ({scene.obstacles[k].kind}) penetrated by '
                        f'{-min_clearance[k] * 1e3:.1f} mm at sample {t}')
    if table < -config.clearance_tol:
        problems.append(f'tool {-table * 1e3:.1f} mm below the table surface')
    if terminal > config.terminal_tol:
        problems.append(f'final sample {terminal:.2e} rad from the goal y_D(T)')
    if limit > config.limit_tol:
        problems.append(f'joint limits exceeded by {limit:.2e} rad')
    if velocity > 1e-9 and steps is not None:
        speed = np.abs(np.diff(y, axis=0)) / steps[:, None] / kin.velocity_limits
        segment, joint = np.unravel_index(int(np.argmax(speed)), speed.shape)
        problems.append(f'velocity limits exceeded on the times sent: segment {segment} '
                        f'({steps[segment]:.4f} s) moves {kin.joint_names[joint]} at '
                        f'{speed[segment, joint]:.2f}x its limit')
    elif velocity > 1e-9:
        problems.append(f'velocity limits exceeded by {velocity:.2e} rad per sample')
    body = body_check(y, scene, kin, config)
    if config.whole_arm:
        problems += body.problems
    return Verification(not problems, '; '.join(problems), min_clearance, clearance, table,
                        terminal, limit, velocity, body.clearance, body.table_clearance,
                        body.clearances)


def body_check(trajectory, scene, kin, config=None):
    """Check every collision sphere of the arm with exact FK: out of the bodies, above the table.

    Parameters
    ----------
    trajectory : array_like, shape (T, 7)
    scene : Scene
    kin : ArmKinematics
    config : AdaptationConfig, optional
        ``clearance_tol`` (m) is the tolerance.

    Returns
    -------
    SimpleNamespace
        ``clearances`` (T, K): min over spheres of ``||c_s - O_k|| - r_s - body_k`` (m);
        ``clearance``: its minimum (inf without obstacles); ``table_clearances`` (T,): the
        lowest sphere bottom above the table surface (m) and ``table_clearance`` its minimum
        (inf without spheres); ``problems``: list of str, one per object entered and for the
        table.
    """
    config = config or AdaptationConfig()
    y = np.array(trajectory, dtype=float)
    if y.ndim != 2 or y.shape[1] != kin.n_joints:
        raise ValueError(f'trajectory must have shape (T, {kin.n_joints}), got {y.shape}')
    centres, radii = kin.collision_spheres(y)                          # (T, S, 3), (S,)
    objects, _ = scene.obstacle_arrays()
    bodies = scene.body_radii()
    gaps = (np.linalg.norm(centres[:, None, :, :] - objects[None, :, None, :], axis=3)
            - radii - bodies[:, None])                                 # (T, K, S)
    problems = []
    clearances = np.full((y.shape[0], len(bodies)), np.inf)
    if radii.size and bodies.size:
        clearances = gaps.min(axis=2)
        for k in np.flatnonzero(clearances.min(axis=0) < -config.clearance_tol):
            t, sphere = np.unravel_index(np.argmin(gaps[:, k]), gaps[:, k].shape)
            problems.append(f'link {kin.sphere_links[sphere]} enters the body of obstacle {k} '
                            f'({scene.obstacles[k].kind}, body radius '
                            f'{scene.obstacles[k].body_radius:.3f} m) by '
                            f'{-gaps[t, k, sphere] * 1e3:.1f} mm at sample {t}')
    heights = centres[..., 2] - radii - scene.table.surface_height       # (T, S)
    table_clearances = (heights.min(axis=1) if radii.size
                        else np.full(y.shape[0], np.inf))
    table = float(heights.min()) if heights.size else np.inf
    if table < -config.clearance_tol:
        t, sphere = np.unravel_index(np.argmin(heights), heights.shape)
        problems.append(f'link {kin.sphere_links[sphere]} {-table * 1e3:.1f} mm below the '
                        f'table surface at sample {t}')
    clearance = float(clearances.min()) if clearances.size else np.inf
    return SimpleNamespace(clearances=clearances, clearance=clearance,
                           table_clearances=table_clearances, table_clearance=table,
                           problems=problems)


def _segment_times(times, n_points):
    """Return the segment durations (T-1,) of ``times`` (T,), or raise ValueError."""
    times = np.asarray(times, dtype=float).reshape(-1)
    if times.shape != (n_points,):
        raise ValueError(f'times must have {n_points} entries (one per sample), got '
                         f'{times.shape[0]}')
    if not np.all(np.isfinite(times)):
        raise ValueError('times must be finite')
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        raise ValueError(f'times must increase strictly (segment {int(np.argmin(steps))} '
                         f'lasts {float(np.min(steps)):.3g} s)')
    return steps


def _endpoint_problems(y_D, scene, kin, config):
    """Return reasons why no feasible trajectory can exist (start or goal infeasible)."""
    problems = []
    points = {'start y_D(0)': y_D[0], 'goal y_D(T)': y_D[-1]}
    for name, q in points.items():
        if not kin.within_limits(q, tol=config.limit_tol):
            problems.append(f'{name} is outside the joint limits')
        tool = kin.fk(q)
        for k, obstacle in enumerate(scene.obstacles):
            gap = np.linalg.norm(tool - obstacle.center) - obstacle.radius
            if gap < -config.clearance_tol:
                problems.append(f'{name} puts the tool {-gap * 1e3:.1f} mm inside obstacle {k} '
                                f'({obstacle.kind}, d_k = {obstacle.radius:.3f} m)')
        height = tool[2] - scene.table.surface_height
        if height < -config.clearance_tol:
            problems.append(f'{name} puts the tool {-height * 1e3:.1f} mm below the table')
        elif height < config.table_margin - config.clearance_tol:
            problems.append(f'{name} puts the tool {height * 1e3:.1f} mm above the table, less '
                            f'than the table margin {config.table_margin * 1e3:.1f} mm '
                            '(AdaptationConfig.table_margin)')
        if config.whole_arm:
            body = body_check(q[None], scene, kin, config)
            problems += [f'{name}: {text.replace(" at sample 0", "")}'
                         for text in body.problems]
            lowest = body.table_clearance
            if -config.clearance_tol <= lowest < config.body_table_margin - config.clearance_tol:
                problems.append(f'{name} puts a link {lowest * 1e3:.1f} mm above the table, '
                                f'less than the body table margin '
                                f'{config.body_table_margin * 1e3:.1f} mm '
                                '(AdaptationConfig.body_table_margin)')
    return problems


# ---------------------------------------------------------------------- public entry point
def _check_adapt_inputs(y_D, var_D, scene, weights, kin, config):
    y_D = check_trajectory(y_D, 'y_D')
    var_D = check_trajectory(var_D, 'var_D', y_D.shape[0])
    if np.any(var_D < 0):
        raise ValueError('var_D must be non-negative')
    if not isinstance(scene, Scene):
        raise ValueError(f'scene must be a Scene, got {type(scene).__name__}')
    if not isinstance(weights, RewardWeights):
        raise ValueError(f'weights must be RewardWeights, got {type(weights).__name__}')
    if kin.n_joints != 7:
        raise ValueError(f'the kinematics must have 7 joints, got {kin.n_joints}')
    config = config or AdaptationConfig()
    if not isinstance(config, AdaptationConfig):
        raise ValueError(f'config must be an AdaptationConfig, got {type(config).__name__}')
    return y_D, var_D, config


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
    started = time.perf_counter()
    y_D, var_D, config = _check_adapt_inputs(y_D, var_D, scene, weights, kin, config)
    problems = _endpoint_problems(y_D, scene, kin, config)
    if problems:
        return _result(y_D, y_D, var_D, scene, weights, kin, config, 'invalid_input',
                       '; '.join(problems) + ': no feasible trajectory exists', [], [], 0, 0,
                       started)
    problem = _Problem(y_D, var_D, scene, weights, kin, config)
    if config.solver == 'slsqp':
        y, status, reason, times, iters, solves = _run_slsqp(problem, started)
        return _result(y, y_D, var_D, scene, weights, kin, config, status, reason, times,
                       iters, solves, 0, started)
    y, status, reason, times, iters, solves, admm = _run_osqp(problem, started)
    result = _result(y, y_D, var_D, scene, weights, kin, config, status, reason, times, iters,
                     solves, admm, started)
    if result.success or status == 'time_limit' or not config.whole_fallback or \
            config.mode != 'mpc':
        return result
    whole = replace(config, mode='whole')
    y, status, reason, times, iters, solves, admm = _run_osqp(
        _Problem(y_D, var_D, scene, weights, kin, whole), started)
    fallback = _result(y, y_D, var_D, scene, weights, kin, whole, status, reason, times, iters,
                       solves, admm, started)
    if not fallback.success:
        return result  # the MPC's own failure names the first problem met
    return replace(fallback, reason=f'receding-horizon MPC failed ({result.reason}); '
                                    'solved by the whole-trajectory SQP fallback')


def _initial_guess(problem):
    """Return the starting trajectory (T, 7): y_D inside the limits, velocity-feasible."""
    y = problem.kin.clip(problem.y_D)
    y[0] = problem.y_D[0]  # fixed, even if a rounding puts it a hair outside the limits
    if problem.max_step is not None:
        for t in range(1, problem.T):
            y[t] = np.minimum(np.maximum(y[t], y[t - 1] - problem.max_step),
                              y[t - 1] + problem.max_step)
    return y


def _windows(problem):
    """Yield (start i, length L, samples kept) of the windows in order."""
    config = problem.config
    last = problem.T - 1
    if config.mode == 'whole':
        yield 0, last, last
        return
    i = 0
    while i < last:
        L = min(config.horizon, last - i)
        if last - (i + config.step) < config.horizon:
            # the next window would be a short terminal one: reach the goal from here, so
            # the terminal constraint is always seen at least T_p samples ahead
            L = last - i
        keep = L if i + L == last else config.step
        yield i, L, keep
        i += keep


def _run_osqp(problem, started):
    config = problem.config
    deadline = started + config.time_limit
    y = _initial_guess(problem)
    solvers = {}
    step_times, iterations = [], []
    solves = admm = 0
    status, reason = 'converged', ''
    lin, prev_qp, warm, shift = None, None, None, 0
    for i, L, keep in _windows(problem):
        tic = time.perf_counter()
        terminal = i + L == problem.T - 1
        times = np.arange(i + 1, i + L + 1)
        next_time = None if terminal else i + L + 1
        lin = _next_linearisation(problem, y, lin, times, next_time)
        # whole arm: windows with a sphere near an object or the table get the body rows
        body = problem.whole_arm and _body_near(problem, lin)
        qp = _window_qp(solvers, problem, L, terminal, body)
        warm = qp.cold_start() if prev_qp is None else _shift_warm(prev_qp, qp, warm, shift)
        twin = None
        if problem.whole_arm and not body:   # switched to if an iterate comes near
            twin = partial(_window_qp, solvers, problem, L, terminal, True)
        try:
            outcome = _sqp_window(problem, qp, times, y[i], lin, next_time, deadline, warm,
                                  twin)
        except RuntimeError as exc:
            outcome = _WindowOutcome(lin, 'infeasible', str(exc), 0, 0, 0, None, qp)
        lin, warm, prev_qp, shift = outcome.lin, outcome.warm, outcome.qp, keep
        y[times] = lin.Y
        step_times.append(time.perf_counter() - tic)
        iterations.append(outcome.iterations)
        solves += outcome.qp_solves
        admm += outcome.qp_iterations
        if outcome.status != 'converged':
            if outcome.status == 'iteration_limit':
                status, reason = 'iteration_limit', f'window at sample {i}: {outcome.reason}'
            else:
                status = outcome.status
                reason = f'window at sample {i}: {outcome.reason}'
                _fill_tail(problem, y, i + L)
                break
        lin = _shift_linearisation(lin, keep, next_time)
        if lin is None and next_time is not None:
            for t in range(i + L + 1, min(i + L + 1 + keep, problem.T)):
                y[t] = problem.guess_next(y[t - 1], t)  # seed the samples entering the window
    return y, status, reason, step_times, iterations, solves, admm


def _window_qp(solvers, problem, L, terminal, body):
    """Return the (cached) window QP of length L, with body rows if ``body``."""
    key = (L, terminal, bool(body))
    if key not in solvers:
        solvers[key] = _WindowQP(problem, L, terminal, bool(body))
    return solvers[key]


def _next_linearisation(problem, y, lin, times, next_time):
    """Return the iterate of the window ``times``: the shifted previous one, else fresh FK."""
    if lin is not None and lin.Y.shape[0] == times.size:
        return lin
    return _linearise(problem, y[times], next_time)


def _shift_linearisation(lin, keep, next_time):
    """Drop the ``keep`` committed samples and append the rollout sample (when step is 1)."""
    if next_time is None or keep != 1 or lin.next_y is None:
        return None
    shifted = _Linearisation(np.vstack([lin.Y[1:], lin.next_y[None]]), lin.tool_all[1:],
                             lin.jac_all[1:])
    if lin.obstacle_dist is not None:
        shifted.obstacle_dist = lin.obstacle_dist[:, 1:]
    if lin.obstacle_rows is not None:
        shifted.obstacle_rows = lin.obstacle_rows[:, 1:]
    if lin.terms is not None:   # the new window's y_fixed is the committed sample Y[0]
        shifted.terms = lin.terms.shifted()
    if lin.chain is not None:
        c = lin.chain
        shifted.chain = ChainPass(c.tool[1:], c.jac[1:], c.centres[1:], c.axes[1:],
                                  c.origins[1:])
        if lin.body_gap is not None:
            shifted.body_gap = lin.body_gap[1:]
    return shifted


def _fill_tail(problem, y, start):
    """Fill samples after ``start`` with the imitation (the run stopped early)."""
    y[start + 1:] = problem.y_D[start + 1:]


def _result(y, y_D, var_D, scene, weights, kin, config, status, reason, step_times,
            iterations, solves, admm, started):
    y = np.array(y, dtype=float)
    check = verify(y, y_D, scene, kin, config)
    success = status in ('converged', 'iteration_limit') and check.ok
    if status in ('converged', 'iteration_limit') and not check.ok:
        status = 'infeasible' if status == 'converged' else status
        reason = (reason + '; ' if reason else '') + 'verification failed: ' + check.reason
    elif not check.ok and status != 'invalid_input':
        reason = (reason + '; ' if reason else '') + 'unverified: ' + check.reason
    value = reward(y, y_D, var_D, scene, weights, kin)
    states = np.linalg.solve(config.C, (y - y_D).T).T
    actions = (np.linalg.pinv(config.B) @ (states[1:] - states[:-1] @ config.A.T).T).T
    return AdaptationResult(
        trajectory=y, reward=value, status=status, success=bool(success), reason=reason,
        step_times=np.array(step_times, dtype=float),
        total_time=time.perf_counter() - started,
        sqp_iterations=np.array(iterations, dtype=int), qp_solves=int(solves),
        qp_iterations=int(admm),
        min_clearance={k: float(c) for k, c in enumerate(check.min_clearance)},
        table_clearance=check.table_clearance, terminal_error=check.terminal_error,
        states=states, actions=actions, tool_path=kin.fk(y), mode=config.mode,
        solver=config.solver, body_clearance=check.body_clearance,
        body_table_clearance=check.body_table_clearance)


# ---------------------------------------------------------------------- SLSQP reference
class _WindowNLP:
    """The nonlinear window problem for ``scipy.optimize.minimize(method='SLSQP')``."""

    def __init__(self, problem, times, y_fixed, terminal, Y0=None):
        self.problem, self.times, self.y_fixed = problem, times, y_fixed
        self.terminal = terminal
        self.L = times.size
        self._key, self._fk, self._chain = None, None, None
        self.body_pairs = None
        if problem.whole_arm and Y0 is not None:
            # whole arm: the (sample, object, sphere) pairs near the start of the window
            gap = _body_gaps(problem, _Linearisation(Y0, None, None,
                                                     chain=problem.kin.chain_pass(Y0)))
            near = np.nonzero(gap < _SLSQP_BODY_DISTANCE)
            if near[0].size:
                self.body_pairs = near

    def _kinematics(self, x):
        key = x.tobytes()
        if key != self._key:
            self._key = key
            self._chain = self.problem.kin.chain_pass(x.reshape(self.L, 7))
            self._fk = self._chain.tool, self._chain.jac
        return self._fk

    def _body(self, x):
        """Return the gaps (P,) of the window's near body pairs (>= 0: clear)."""
        p = self.problem
        self._kinematics(x)
        t, k, s = self.body_pairs
        centres = self._chain.centres[t, s]
        out = centres[:, 2] - p.body_height[s]
        on_object = k < p.K
        out[on_object] = (np.linalg.norm(centres[on_object] - p.centers[k[on_object]], axis=1)
                          - p.body_clear[k[on_object], s[on_object]])
        return out

    def _body_jac(self, x):
        """Return the Jacobian (P, 7L) of :meth:`_body`."""
        p = self.problem
        self._kinematics(x)
        t, k, s = self.body_pairs
        jac = p.kin.sphere_jacobians(self._chain, t, s)                  # (P, 3, 7)
        normal = np.zeros((t.size, 3))
        normal[:, 2] = 1.0
        on_object = k < p.K
        diff = self._chain.centres[t[on_object], s[on_object]] - p.centers[k[on_object]]
        normal[on_object] = diff / np.maximum(np.linalg.norm(diff, axis=1), 1e-9)[:, None]
        out = np.zeros((t.size, 7 * self.L))
        columns = 7 * t[:, None] + np.arange(7)
        out[np.arange(t.size)[:, None], columns] = np.einsum('pa,pai->pi', normal, jac)
        return out

    def objective(self, x):
        """Return the window cost F (to minimise) and its gradient, shape (7L,)."""
        p = self.problem
        tool, jac = self._kinematics(x)
        terms = p.sample_terms(self.times[0], x.reshape(self.L, 7), self.y_fixed, tool, jac)
        value, grad = _window_evaluation(p, terms, self.L)[:2]
        return value, grad.ravel()

    def constraints(self):
        """Return the SLSQP constraint dictionaries (inequalities >= 0, terminal equality)."""
        p, L = self.problem, self.L
        cons = [{'type': 'ineq', 'fun': self._clearance, 'jac': self._clearance_jac}]
        if self.body_pairs is not None:
            cons.append({'type': 'ineq', 'fun': self._body, 'jac': self._body_jac})
        if p.max_step is not None:
            diff = sp.eye(7 * L, format='csr') - sp.eye(7 * L, k=-7, format='csr')
            diff = diff.toarray()
            offset = np.zeros(7 * L)
            offset[:7] = self.y_fixed
            bound = p.max_step_flat[:7 * L]
            cons.append({'type': 'ineq', 'fun': lambda x: bound - (diff @ x - offset),
                         'jac': lambda x: -diff})
            cons.append({'type': 'ineq', 'fun': lambda x: bound + (diff @ x - offset),
                         'jac': lambda x: diff})
        if self.terminal:
            select = np.zeros((7, 7 * L))
            select[:, 7 * (L - 1):] = np.eye(7)
            goal = p.goal
            cons.append({'type': 'eq', 'fun': lambda x: x[7 * (L - 1):] - goal,
                         'jac': lambda x: select})
        return cons

    def _clearance(self, x):
        p = self.problem
        tool, _ = self._kinematics(x)
        dist = np.linalg.norm(tool[None] - p.centers[:, None], axis=2)
        return np.concatenate([(dist - p.clear_min[:, None]).ravel(),
                               tool[:, 2] - p.height_min])

    def _clearance_jac(self, x):
        p, L = self.problem, self.L
        tool, jac = self._kinematics(x)
        diff = tool[None] - p.centers[:, None]
        dist = np.maximum(np.linalg.norm(diff, axis=2), 1e-9)
        grad_obs = np.einsum('kta,tai->kti', diff / dist[:, :, None], jac)
        out = np.zeros((p.K * L + L, 7 * L))
        rows = np.arange(L)
        for k in range(p.K):
            for a in range(7):
                out[k * L + rows, 7 * rows + a] = grad_obs[k, :, a]
        for a in range(7):
            out[p.K * L + rows, 7 * rows + a] = jac[:, 2, a]
        return out


def _slsqp_window(problem, times, y_fixed, Y0, terminal):
    from scipy.optimize import minimize

    nlp = _WindowNLP(problem, times, y_fixed, terminal, Y0)
    bounds = list(zip(np.tile(problem.lower, times.size), np.tile(problem.upper, times.size)))
    result = minimize(nlp.objective, Y0.ravel(), jac=True, method='SLSQP', bounds=bounds,
                      constraints=nlp.constraints(),
                      options={'maxiter': problem.config.max_sqp_iterations * 10,
                               'ftol': 1e-10})
    Y = np.clip(result.x.reshape(times.size, 7), problem.lower, problem.upper)
    return Y, result


def _run_slsqp(problem, started):
    """Solve the same windows as the OSQP path with SLSQP on the nonlinear problem.

    Returns
    -------
    tuple
        (trajectory (T, 7), status, reason, step times, iterations per window, total
        iterations).
    """
    config = problem.config
    deadline = started + config.time_limit
    y = _initial_guess(problem)
    step_times, iterations = [], []
    status, reason = 'converged', ''
    previous = None
    for i, L, keep in _windows(problem):
        if time.perf_counter() > deadline:
            status, reason = 'time_limit', f'time limit reached at sample {i}'
            _fill_tail(problem, y, i)
            break
        tic = time.perf_counter()
        times = np.arange(i + 1, i + L + 1)
        if previous is not None:  # same warm start as the OSQP path: shift, then roll out
            overlap = previous[keep:]
            y[times[:overlap.shape[0]]] = overlap
            for t in times[overlap.shape[0]:]:
                y[t] = problem.guess_next(y[t - 1], t)
        Y, result = _slsqp_window(problem, times, y[i], y[times], i + L == problem.T - 1)
        y[times] = Y
        previous = Y
        step_times.append(time.perf_counter() - tic)
        iterations.append(int(result.nit))
        if not result.success:
            if result.status == 9:  # iteration limit
                status = 'iteration_limit'
            # other SLSQP exits (e.g. line-search trouble at a converged point) are judged by
            # the final verification instead of stopping the run
            reason = reason or f'window at sample {i}: SLSQP {result.message}'
    return y, status, reason, step_times, iterations, int(sum(iterations))
