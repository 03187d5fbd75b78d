"""Settings of the movement adaptation: :class:`AdaptationConfig` and the mode and status names."""

from dataclasses import dataclass, field

import numpy as np

from coadapt_ros.util.validation import is_integer_at_least

#: Statuses of an :class:`~coadapt_ros.adaptation.AdaptationResult`.
STATUSES = ('converged', 'iteration_limit', 'infeasible', 'time_limit', 'invalid_input')


def _identity():
    return np.eye(7)


def _a_default():
    return 0.9 * np.eye(7)


#: QP solvers of the whole-trajectory SQP (``AdaptationConfig.whole_qp_solver``).
WHOLE_QP_SOLVERS = ('clarabel', 'osqp')

#: Solvers tried on an MPC window's QP before OSQP (``AdaptationConfig.window_qp_solver``).
WINDOW_QP_SOLVERS = ('active_set', 'daqp')

#: Adaptation modes: receding-horizon MPC windows, or one SQP over the whole trajectory.
MODES = ('mpc', 'whole')


#: Settings that must be positive finite numbers, and those that must be finite and >= 0.
_POSITIVE = ('trust_region', 'trust_region_min', 'trust_region_max', 'penalty', 'penalty_max',
             'terminal_penalty', 'duration', 'time_limit', 'f_tol', 'step_tol',
             'constraint_tol', 'kkt_tol', 'eps_abs', 'eps_rel', 'eps_fallback',
             'body_eps_fallback', 'check_step', 'clearance_tol', 'terminal_tol',
             'velocity_scale', 'body_check_distance', 'guide_weight')
_NON_NEGATIVE = ('obstacle_margin', 'table_margin', 'limit_tol', 'body_margin', 'end_ramp',
                 'segment_margin', 'body_table_margin')
#: The settings that are plain numbers (checked to be numbers before their ranges).
_REAL_FIELDS = _POSITIVE + _NON_NEGATIVE + ('accept_ratio',)
_NUMBER_TYPES = (int, float, np.number)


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
    end_ramp : float
        With the velocity limits: the trajectory starts and ends at rest, with the
        acceleration ``v_max / end_ramp`` per joint. Within ``end_ramp`` seconds of either
        end a segment may move a joint only what that acceleration allows from rest (and to
        rest at the goal): the velocity bound rises from zero to the limit over the first
        ``end_ramp`` seconds and falls back to zero over the last (0: the velocity limits
        everywhere, the paper's constraint). Default 0.5 s (3 rad/s^2 for Baxter's 1.5 rad/s
        joints): an adapted plan must not leave the start or reach the goal at full speed (a
        jerk no controller follows, and a fast chord the samples do not show). The
        verification checks the same bounds, on the real times when given.
    duration : float
        Trajectory duration (s) for the velocity limits.
    velocity_scale : float
        Fraction of the arm's velocity limits to use (0, 1].
    time_limit : float
        Wall-clock budget (s) of one :func:`adapt` call; past it the status is 'time_limit'.
    whole_fallback : bool
        If the guided receding-horizon MPC ends without a verified trajectory, run it again
        unguided (the guide's coarse chords may cut a body the fine windows cannot pass);
        if that ends without a verified trajectory too (a greedy window can
        leave the next one no feasible move), solve one whole-trajectory SQP from the
        imitation within the rest of the time budget; the result says so (``mode='whole'``,
        ``reason``). Only applies to ``mode='mpc'`` with OSQP.
    f_tol, step_tol, constraint_tol, kkt_tol : float
        Window convergence: either the predicted merit improvement is below
        ``f_tol * max(1, |merit|)`` or the step is below ``step_tol`` (rad); or, after an
        accepted step strictly inside the trust region, the model predicted the merit change
        to ``f_tol``, the violation is below ``constraint_tol`` (m) and the Lagrangian gradient
        at the new iterate (QP multipliers) is below ``kkt_tol`` times the initial gradient
        scale (this saves the confirming QP where the model is exact). ``constraint_tol``
        is 10 um, a tenth of the smallest margin the constraints carry (``obstacle_margin``):
        at 1 um the whole-trajectory SQP spent its last iterations at the largest penalties
        chasing micrometres with slow, degenerate QPs (one bench scene: 8.4 s, now 2.3 s).
    eps_abs, eps_rel, eps_fallback, osqp_max_iter, osqp_scaling, polish
        OSQP settings. ADMM runs to ``eps_abs/eps_rel`` only to find the active set; the
        polished solution (an exact solve of the reduced KKT system) is what is used. If
        polishing does not succeed, MPC windows try active-set rounds from ADMM's active
        set; failing those the QP is solved again to ``eps_fallback`` within
        ``qp_solvers.TIGHT_MAX_ITER`` iterations and, where even that does not converge,
        ADMM's solution to ``eps_abs`` is the step (degenerate body QPs, see
        ``body_eps_fallback``). Ruiz scaling is off (``osqp_scaling=0``): these small
        windows are well scaled already and scaling made ADMM need ten times the iterations.
        Every step still passes the exact merit test, and the result exact verification.
    active_set_rounds : int
        Active-set rounds tried on each window QP before OSQP (0: always OSQP). Starting
        from the previous QP's active set, a round solves the model's KKT system with the
        active rows as equalities (banded Cholesky); a point that meets every row with
        multipliers of the right sign is the convex QP's exact solution. Most windows of a
        receding horizon keep their active set, so this skips most OSQP calls; the result is
        the same QP solution (tested against OSQP). The first ``qp_solvers.FULL_ROUNDS``
        round (one) exchanges every wrong row at once; the later ones drop the rows with a
        wrong multiplier, else add the most violated row (full exchanges can cycle on the
        body rows' degenerate sets): 24 rounds leave a fifth to none of the OSQP calls that 8
        full exchanges did on the bench scenes. MPC windows only: the rounds use dense
        constraint rows, too large for ``mode='whole'``.
    check_step : float
        :func:`verify` checks the tool and the body clearances along the joint-space chords
        between the samples (what a trajectory controller interpolates), at points at most
        this far apart per joint (rad; 0.005, as adaptation_node checks a command).
    clearance_tol, terminal_tol, limit_tol : float
        Verification tolerances: clearance >= d_k - clearance_tol (m), tool height >= table -
        clearance_tol, terminal error <= terminal_tol (rad), joint and velocity limits within
        limit_tol (rad).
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
    segment_rows : bool
        Whole arm: constrain the segments between samples too, not only the samples. The
        spheres at each segment's midpoint ``(y(t-1) + y(t)) / 2`` (the chord a controller
        interpolates) are candidates of the same body slots, linearised in both samples, and
        in the merit; :func:`verify` checks the chords densely. Default True: a fast segment
        (0.075 rad per joint) can cut 10-15 mm deeper into a body than its two samples.
        The tool's d_k is kept at the midpoints too (to half of ``clearance_tol``).
    segment_margin : float
        The clearance (m) beyond ``r_s + body_k`` (and above the table) the segment midpoints
        keep, at most ``body_margin``: 2 mm, so that a link sliding along a body at the
        samples' 5 mm leaves the segment rows inactive (a midpoint row active together with
        the rows of both its samples would be nearly dependent, and the QP degenerate); they
        act where a chord dips more than 3 mm below its samples.
    body_rows : int
        Body-row slots per window sample: the nearest sphere-object and sphere-table pairs
        (of the sample and of the segment into it). Six: with four, a link pressed against
        an object filled the slots and a near pair outside them was pushed in by the step,
        which the merit then rejected (random bench scenes: 30% fewer QPs with six).
    body_check_distance : float
        Pairs with a gap below this (m) at the iterate may enter the QP; every pair is in the
        merit and in the verification.
    body_eps_fallback : float
        ``eps_fallback`` of QPs with body rows: their active rows are often degenerate (a
        link pressed against an object while the trust region binds), where ADMM takes
        tens of thousands of iterations to 1e-7; the merit test and the exact verification
        still judge every step.
    guide_samples : int
        ``mode='mpc'``: samples of the coarse whole-trajectory plan that guides the
        receding horizon (0: none). The imitation is resampled onto this many samples, the
        whole-trajectory SQP places the arm on one side of every body there, and the
        windows refine it: new samples are seeded about the guide and each window's last
        sample carries a cost-to-go model about it (:meth:`.problem.Problem.tail_cost`).
        Without it a window meets a body only when the body enters its 11 samples, and
        presses against it from the side it happens to be on (a link dragged along an
        object for 50 samples, rewards 14 times the whole-trajectory optimum) or leaves the
        later windows no way to the goal. 41: every fifth sample of a 200-sample plan.
    guide_weight : float
        Curvature (reward units per rad^2, per joint) of the cost-to-go model that holds a
        window's last sample near the guide: several times the imitation weight, so the
        window ends on the guide's side of a body.
    whole_qp_solver : {'clarabel', 'osqp'}
        Solver of the whole trajectory's QPs (the guide, ``mode='whole'`` and the fallback):
        Clarabel's interior point (an interior-point method does not mind the degenerate
        active body rows, and its time hardly depends on the active set), or OSQP (ADMM, as
        the windows' fallback is).
    window_qp_solver : {'active_set', 'daqp'}
        The MPC windows' first solver (see ``active_set_rounds``; OSQP decides what it
        leaves): the active-set rounds, or DAQP's dual active-set method.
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
    end_ramp: float = 0.5
    duration: float = 10.0
    velocity_scale: float = 1.0
    time_limit: float = 5.0
    whole_fallback: bool = True
    f_tol: float = 1e-4
    kkt_tol: float = 1e-2
    step_tol: float = 1e-7
    constraint_tol: float = 1e-5
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    eps_fallback: float = 1e-7
    osqp_max_iter: int = 20000
    osqp_scaling: int = 0
    polish: bool = True
    active_set_rounds: int = 24
    check_step: float = 0.005
    clearance_tol: float = 1e-3
    terminal_tol: float = 1e-4
    limit_tol: float = 1e-5
    whole_arm: bool = True
    body_margin: float = 5e-3
    body_table_margin: float = 0.003
    segment_rows: bool = True
    segment_margin: float = 2e-3
    body_rows: int = 6
    body_check_distance: float = 0.02
    body_eps_fallback: float = 1e-5
    guide_samples: int = 41
    guide_weight: float = 100.0
    whole_qp_solver: str = 'clarabel'
    window_qp_solver: str = 'active_set'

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
            if not is_integer_at_least(value, 1):
                raise ValueError(f'{name} must be a positive integer, got {value!r}')
        for name in ('active_set_rounds', 'osqp_scaling', 'guide_samples'):
            rounds = getattr(self, name)
            if not is_integer_at_least(rounds, 0):
                raise ValueError(f'{name} must be an integer >= 0, got {rounds!r}')
        if self.guide_samples == 1:
            raise ValueError('guide_samples must be 0 (no guide) or at least 2, got 1')
        if self.step > self.horizon:
            raise ValueError(f'step ({self.step}) cannot exceed the horizon ({self.horizon})')
        if self.mode not in MODES:
            raise ValueError(f"mode must be 'mpc' or 'whole', got {self.mode!r}")
        if self.whole_qp_solver not in WHOLE_QP_SOLVERS:
            raise ValueError(f'whole_qp_solver must be one of {WHOLE_QP_SOLVERS}, got '
                             f'{self.whole_qp_solver!r}')
        if self.window_qp_solver not in WINDOW_QP_SOLVERS:
            raise ValueError(f'window_qp_solver must be one of {WINDOW_QP_SOLVERS}, got '
                             f'{self.window_qp_solver!r}')
        if self.solver not in ('osqp', 'slsqp'):
            raise ValueError(f"solver must be 'osqp' or 'slsqp', got {self.solver!r}")
        for name in _REAL_FIELDS:
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, _NUMBER_TYPES):
                raise ValueError(f'{name} must be a number, got {value!r}')
        for name in _POSITIVE:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a positive finite number, got {value!r}')
        for name in ('whole_arm', 'segment_rows', 'velocity_limits', 'whole_fallback',
                     'polish'):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f'{name} must be True or False, got {getattr(self, name)!r}')
        for name in _NON_NEGATIVE:
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)!r}')
        if not 0 < self.accept_ratio < 1:
            raise ValueError(f'accept_ratio must be in (0, 1), got {self.accept_ratio}')
        if self.velocity_scale > 1:
            raise ValueError(f'velocity_scale must be in (0, 1], got {self.velocity_scale}')
