"""Solvers of the assembled window QP, behind one interface: ``solve(warm)``.

Each solver belongs to one :class:`~coadapt_ros.adaptation.qp.WindowQP` and solves the QP
its last ``assemble`` left. ``solve`` returns a :class:`QPSolution`,
or None where the solver cannot decide the QP (the window QP then asks the next one):

- :class:`ActiveSetRounds`: a few rounds from the previous QP's active set (shifted with the
  window) on the model's KKT system, with those rows as equalities (banded Cholesky of the
  Hessian, Schur complement on the active rows). A point meeting every row with multipliers
  of the right sign is the convex QP's exact solution. Consecutive windows share 10 of 11
  samples, so their active sets rarely change.
- :class:`OSQPSolver`: OSQP on the layout's fixed sparsity pattern (set up once, later solves
  only ``update(q, l, u, Px, Ax)`` and warm-start); ADMM finds the active set and the
  polished solution is used. Where polishing fails (degenerate active rows, common with
  body rows), MPC windows start the active-set rounds from ADMM's active set; failing those
  (and for the whole trajectory's QP), the QP is solved again to ``eps_fallback`` within
  ``TIGHT_MAX_ITER`` iterations, else ADMM's own solution (to ``eps_abs``) is the step: the
  SQP's exact merit test judges every step, the verification the result. It always answers
  (``step`` None when the QP was not solved).
- :class:`DAQPSolver` (``window_qp_solver='daqp'``): DAQP's dual active-set method in place
  of the active-set rounds, on the same hard QP (same solutions; the rounds are kept as the
  default because they took about half DAQP's time per window QP on the bench scenes).
- :class:`ClarabelSolver` (``whole_qp_solver='clarabel'``, the default): the whole
  trajectory's QP by Clarabel's interior-point method, where OSQP's ADMM needs thousands of
  iterations on degenerate body rows.
"""

from dataclasses import dataclass

import clarabel
import daqp
import numpy as np
import osqp
from scipy.linalg.lapack import dpbtrs, dpotrf, dpotrs, dtbtrs
import scipy.sparse as sp

_SOLVED = osqp.SolverStatus.OSQP_SOLVED
_PRIMAL_TOL = 1e-9   # row violation (rad or m) an active-set solution may have
_DUAL_TOL = 1e-10    # multiplier of the wrong sign taken as zero
ACTIVE_SET_STATUS = 'solved by active-set rounds'
#: Rounds that exchange every wrong row at once; later rounds drop the wrong rows or add one.
FULL_ROUNDS = 1
#: Active-set rounds from ADMM's active set where OSQP's polishing failed.
POLISH_ROUNDS = 30
#: ADMM iterations of the tight re-solve: degenerate body QPs may need 20000 and more (0.1-0.2
#: s each for a window, 1 s for the whole trajectory), for a step the merit test judges
#: anyway.
TIGHT_MAX_ITER = 2000
#: ADMM multipliers below this share of the largest count as inactive rows.
_ADMM_DUAL_FLOOR = 1e-6
#: DAQP's infinity (bounds beyond it are absent) and its exit flag of a solved QP.
_DAQP_INF = 1e30
_DAQP_SOLVED = 1
_DAQP_EQUALITY = 5
_NO_ROWS = np.empty(0, dtype=int)
_NO_ROWS.setflags(write=False)


@dataclass
class QPSolution:
    """A window QP's answer (see ``WindowQP.solve``).

    Attributes
    ----------
    step : ndarray, shape (L, 7) or None
        dY, None if the solver failed.
    value : float or None
        The model's optimal value (the change of the model cost F).
    iterations : int
        ADMM iterations (0 for the active-set rounds).
    status : str
        The solver's status text.
    x, duals : ndarray or None
        Primal (n,) and dual (m,) solution in OSQP's layout.
    """

    step: np.ndarray
    value: float
    iterations: int
    status: str
    x: np.ndarray = None
    duals: np.ndarray = None


def _guessed_rows(duals, rows_end, fixed):
    """Return the first active set (rows, upper-bound flags) of the active-set rounds.

    The rows ``fixed`` (kept active), then the rows before ``rows_end`` with a non-zero
    multiplier in ``duals`` (OSQP's signs: > 0 on an upper bound), or ``fixed`` alone.
    """
    if duals is None:
        return fixed, np.zeros(fixed.size, dtype=bool)
    found = np.flatnonzero(duals[:rows_end])
    upper = duals[found] > 0.0
    if not fixed.size:
        return found, upper
    return (np.concatenate([fixed, found]),
            np.concatenate([np.zeros(fixed.size, dtype=bool), upper]))


class ActiveSetRounds:
    """Active-set rounds on the model's KKT system (MPC windows; see the module notes).

    Parameters
    ----------
    qp : WindowQP
    """

    def __init__(self, qp):
        self.qp = qp
        lay = qp.layout
        self.rounds = qp.problem.config.active_set_rounds
        self._dense = np.zeros((lay.row_slack + (7 if qp.terminal else 0), lay.n_y))
        # U^-T a_i of each row a_i met in one solve (P = U^T U fixed there), row by row:
        # LAPACK solves right-hand sides one by one, so rows solved apart equal rows together
        self._half = np.empty_like(self._dense)
        self._known = np.zeros(self._dense.shape[0], dtype=bool)
        if qp.terminal:   # the equalities dY(L-1) = target
            self._dense[lay.row_slack:, lay.n_y - 7:] = np.eye(7)

    def solve(self, warm, rounds=None):
        """Solve the QP by a few active-set rounds, or return None to leave it to OSQP.

        The active set is guessed from the duals of ``warm`` (the previous QP's multipliers,
        shifted for a new window; none: the unconstrained minimiser). Each round solves the
        equality-constrained model (banded Cholesky of P, Schur complement on the active
        rows), drops rows with a multiplier of the wrong sign and adds violated ones (the
        first round: the most violated physical row of each sample, else every violated
        row; later rounds: the most violated one). A
        point that satisfies every row with multipliers of the right sign (and below the
        slack penalty, so zero slacks are optimal) satisfies the KKT conditions of the convex
        QP: it is the QP's solution, found without OSQP. A terminal window keeps its terminal
        equalities active (zero terminal slack). Windows whose active set does not settle in
        ``rounds`` (default ``active_set_rounds``), or whose optimum needs a slack, are left
        to OSQP.
        """
        qp, lay = self.qp, self.qp.layout
        duals = None if warm is None else warm[1]
        rows_end = lay.row_slack
        chol = qp.factor()
        if chol is None:
            return None
        A = self._dense
        A.reshape(-1)[lay.dense_dst] = qp.a_values[lay.dense_src]
        known, half_rows = self._known, self._half
        known[:] = False
        lo, hi = qp.l_vec[:rows_end], qp.u_vec[:rows_end]
        fixed = _NO_ROWS
        if qp.terminal:   # y(T-1) = y_D(T-1): 7 equality rows after the others, kept active
            target = qp.u_vec[lay.row_terminal:lay.row_terminal + 7]
            lo, hi = np.concatenate([lo, target]), np.concatenate([hi, target])
            fixed = np.arange(rows_end, rows_end + 7)
        grad = qp.grad.reshape(-1)
        dy_free = dpbtrs(chol, -grad)[0]
        active, upper = _guessed_rows(duals, rows_end, fixed)
        finite = np.isfinite(np.where(upper, hi[active], lo[active]))
        active, upper = active[finite], upper[finite]
        low_ok, high_ok = lo - _PRIMAL_TOL, hi + _PRIMAL_TOL
        if qp.terminal:
            # rows on the last sample alone (box, obstacles, table) are implied by the
            # equalities (the goal was checked feasible) and would make them dependent
            implied = np.isin(active, lay.last_sample_rows)
            active, upper = active[~implied], upper[~implied]
            low_ok[lay.last_sample_rows] = -np.inf
            high_ok[lay.last_sample_rows] = np.inf
        for round_ in range(self.rounds if rounds is None else rounds):
            if active.size:
                rows = A[active]
                bound = np.where(upper, hi[active], lo[active])
                # P = U^T U: the Schur complement A_S P^-1 A_S^T is W^T W, W = U^-T A_S^T
                # (the columns of W of rows met in an earlier round are kept)
                new = active[~known[active]]
                if new.size:
                    half_rows[new] = dtbtrs(chol, A[new].T, trans='T')[0].T
                    known[new] = True
                half = half_rows[active].T
                schur = half.T @ half
                factor, info = dpotrf(schur)
                pivots = factor.diagonal()
                weak = (pivots * pivots < 1e-12 * schur.diagonal()) if info == 0 else None
                if info != 0 or weak.any():
                    if not qp.body_slots:
                        return None   # (nearly) dependent active rows: leave them to OSQP
                    # whole arm: a body row may be implied by limit rows on its sample (a
                    # trust region binding every joint): drop the physical row on the
                    # dependent row's sample (else the dependent row) and go on
                    drop = info - 1 if info != 0 else int(np.flatnonzero(weak)[0])
                    if drop < fixed.size:
                        return None
                    same = ((lay.row_sample[active] == lay.row_sample[active[drop]])
                            & (active >= lay.row_obstacle))
                    same[:fixed.size] = False
                    same[drop] = False
                    if same.any():
                        drop = int(np.flatnonzero(same)[0])
                    keep = np.arange(active.size) != drop
                    active, upper = active[keep], upper[keep]
                    continue
                mult = dpotrs(factor, rows @ dy_free - bound)[0]
                dy = dy_free - dtbtrs(chol, half @ mult)[0]             # P^-1 A_S^T mult
                wrong = np.where(upper, -mult, mult) > _DUAL_TOL   # of the wrong sign
                if fixed.size:
                    wrong[:fixed.size] = False   # equality rows: either sign
            else:
                dy, mult, bound, wrong = dy_free, np.empty(0), np.empty(0), np.empty(0, bool)
            values = A @ dy
            low, high = values < low_ok, values > high_ok
            violated = low | high
            violated[active] = False
            if not violated.any() and not wrong.any():
                return self._solution(dy, grad, active, mult, bound, fixed.size)
            if round_ >= FULL_ROUNDS:
                # the full exchanges did not settle (they can cycle): rows with a wrong
                # multiplier out, else the most violated row in
                if wrong.any():
                    active, upper = active[~wrong], upper[~wrong]
                else:
                    excess = np.where(violated, np.maximum(low_ok - values, values - high_ok),
                                      -1.0)
                    added = int(np.argmax(excess))
                    active = np.append(active, added)
                    upper = np.append(upper, high[added])
                continue
            keep = ~wrong
            # add violated obstacle, table and body rows first: adding every violated row at
            # once also adds limit rows that the physical constraints then make redundant.
            # Of these, only the most violated row of each sample: the body rows of one
            # sample are nearly dependent, and adding them all cost one failed factorisation
            # per dependent row (and the rows with a wrong multiplier one more round each)
            physical = violated[lay.row_obstacle:]
            if physical.any():
                added = lay.row_obstacle + np.flatnonzero(physical)
                excess = np.maximum(low_ok[added] - values[added], values[added] - high_ok[added])
                sample = lay.row_sample[added]
                order = np.lexsort((-excess, sample))
                first = np.ones(order.size, dtype=bool)
                first[1:] = sample[order[1:]] != sample[order[:-1]]
                added = np.sort(added[order[first]])
            else:
                added = np.flatnonzero(violated)
            active = np.concatenate([active[keep], added])
            upper = np.concatenate([upper[keep], high[added]])
        return None

    def _solution(self, dy, grad, active, mult, bound, n_fixed):
        """Return the :class:`QPSolution` of a KKT point, or None if a slack pays.

        The first ``n_fixed`` active rows are the terminal equalities (see
        :func:`_window_duals`).
        """
        qp = self.qp
        rows = np.zeros(qp.layout.row_slack)
        rows[active[n_fixed:]] = mult[n_fixed:]
        duals = _window_duals(qp, rows, mult[:n_fixed] if n_fixed else None)
        if duals is None:
            return None
        value = 0.5 * (float(grad @ dy) - float(mult @ bound))   # using P dY = -g - A_S^T y
        x = np.zeros(qp.n)
        x[:qp.n_y] = dy
        return QPSolution(dy.reshape(qp.L, 7), value, 0, ACTIVE_SET_STATUS, x, duals)


def _window_duals(qp, rows, goal=None):
    """Return the window QP's multipliers (m,) of a solution of its hard QP, or None.

    ``rows`` (row_slack,): the multipliers of the rows before the slacks (OSQP's signs),
    ``goal`` (7,): those of the terminal equalities ``dY(L-1) = target``. A zero slack is
    optimal only while a row's multiplier stays below the slack penalty mu (its slack row
    then takes ``-mu - y``), and a zero terminal error only while ``|nu| <= p`` (the pair
    ``|dY - target| <= e`` takes ``((nu + p) / 2, (nu - p) / 2)``, p the terminal penalty);
    otherwise None (a slack or missing the goal pays: OSQP decides).
    """
    lay = qp.layout
    mu = qp.penalty_used
    duals = np.zeros(qp.m)
    duals[:lay.row_slack] = rows
    slackable = duals[lay.row_obstacle:lay.row_slack]
    if (slackable < -mu).any():
        return None
    duals[lay.row_slack:lay.row_slack + qp.n_s] = -mu - slackable
    if goal is not None:
        penalty = qp.problem.config.terminal_penalty
        if (abs(goal) > penalty).any():
            return None
        r = lay.row_terminal
        duals[r:r + 7] = 0.5 * (goal + penalty)
        duals[r + 7:r + 14] = 0.5 * (goal - penalty)
    return duals


class OSQPSolver:
    """OSQP on the window QP's fixed sparsity pattern, set up on its first QP.

    Parameters
    ----------
    qp : WindowQP
    """

    def __init__(self, qp):
        self.qp = qp
        self.solver = None

    def _setup(self):
        """Create the OSQP solver with the window's fixed sparsity pattern."""
        qp, lay = self.qp, self.qp.layout
        config = qp.problem.config
        P = sp.csc_matrix((lay.p_dummy, lay.p_indices, lay.p_indptr), shape=(qp.n, qp.n))
        A = sp.csc_matrix((np.ones(lay.a_perm.size), lay.a_indices, lay.a_indptr),
                          shape=(qp.m, qp.n))
        self.solver = osqp.OSQP()
        self.solver.setup(P, np.zeros(qp.n), A, np.full(qp.m, -np.inf),
                          np.full(qp.m, np.inf), verbose=False, eps_abs=config.eps_abs,
                          eps_rel=config.eps_rel, max_iter=config.osqp_max_iter,
                          polishing=config.polish, polish_refine_iter=5, warm_starting=True,
                          adaptive_rho=True, adaptive_rho_interval=25, check_termination=10,
                          scaling=config.osqp_scaling)

    def solve(self, warm):
        """Solve the assembled QP with OSQP; return its :class:`QPSolution` (always)."""
        qp, lay = self.qp, self.qp.layout
        if self.solver is None:
            self._setup()
        self.solver.update(q=qp.q, l=qp.l_vec, u=qp.u_vec, Px=qp.p_values[lay.p_perm],
                           Ax=qp.a_values[lay.a_perm])
        if warm is not None:
            self.solver.warm_start(x=warm[0], y=warm[1])
        result = self.solver.solve(raise_error=False)
        info = result.info
        if qp.problem.config.polish and info.status_polish != 1:
            rounds = self._active_set_rounds()
            exact = self._polish_by_active_set(rounds, result)
            if exact is not None:
                return exact
            tight = self._solve_tight()   # capped: else ADMM's own step
            if tight.info.status_val == _SOLVED or info.status_val != _SOLVED:
                result = tight
            info = result.info
        if info.status_val != _SOLVED:
            return QPSolution(None, None, int(info.iter), info.status)
        x = result.x
        return QPSolution(x[:qp.n_y].reshape(qp.L, 7), float(info.obj_val), int(info.iter),
                          info.status, x.copy(), result.y.copy())

    def _active_set_rounds(self):
        """Return the window QP's :class:`ActiveSetRounds` (MPC windows), or None."""
        return next((solver for solver in self.qp.solvers
                     if isinstance(solver, (ActiveSetRounds, DAQPSolver))), None)

    @staticmethod
    def _polish_by_active_set(rounds, result):
        """Return the exact solution from ADMM's active set by active-set rounds, or None."""
        if rounds is None or result.info.status_val != _SOLVED:
            return None
        duals = result.y.copy()
        duals[abs(duals) < _ADMM_DUAL_FLOOR * (1.0 + abs(duals).max())] = 0.0
        return rounds.solve((result.x, duals), POLISH_ROUNDS)

    def _solve_tight(self):
        """Re-solve the current QP to ``eps_fallback`` within ``TIGHT_MAX_ITER`` iterations."""
        config = self.qp.problem.config
        eps = config.body_eps_fallback if self.qp.body_slots else config.eps_fallback
        self.solver.update_settings(eps_abs=eps, eps_rel=eps,
                                    max_iter=min(TIGHT_MAX_ITER, config.osqp_max_iter))
        try:
            return self.solver.solve(raise_error=False)
        finally:
            self.solver.update_settings(eps_abs=config.eps_abs, eps_rel=config.eps_rel,
                                        max_iter=config.osqp_max_iter)


class ClarabelSolver:
    """Clarabel's interior-point method on the whole trajectory's QP (``whole_qp_solver``).

    The rows ``l <= A x <= u`` become the cone constraints ``[A; -A] x + s = [u; -l]``,
    ``s >= 0``, of their finite bounds. An interior-point method does not mind the
    degenerate active body rows on which ADMM needs thousands of iterations, and its time
    hardly depends on the active set. The multipliers are returned in OSQP's layout and
    signs (``y = z_upper - z_lower``: > 0 on an active upper bound), so that the warm starts,
    the obstacle curvature and the certificates read them unchanged. It always answers.

    Parameters
    ----------
    qp : WindowQP
    """

    def __init__(self, qp):
        self.qp = qp
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        lay = qp.layout
        self._P = sp.csc_matrix((np.array(lay.p_dummy), lay.p_indices.copy(),
                                 lay.p_indptr.copy()), shape=(qp.n, qp.n))
        self._A = sp.csc_matrix((np.ones(lay.a_perm.size), lay.a_indices.copy(),
                                 lay.a_indptr.copy()), shape=(qp.m, qp.n))

    def solve(self, warm):
        """Solve the assembled QP; return its :class:`QPSolution` (``warm`` is not used)."""
        qp, lay = self.qp, self.qp.layout
        self._P.data[:] = qp.p_values[lay.p_perm]
        self._A.data[:] = qp.a_values[lay.a_perm]
        upper = np.flatnonzero(np.isfinite(qp.u_vec))
        lower = np.flatnonzero(np.isfinite(qp.l_vec))
        A = sp.vstack([self._A[upper], -self._A[lower]], format='csc')
        b = np.concatenate([qp.u_vec[upper], -qp.l_vec[lower]])
        solver = clarabel.DefaultSolver(self._P, qp.q, A, b,
                                        [clarabel.NonnegativeConeT(b.size)], self.settings)
        result = solver.solve()
        status = str(result.status)
        if result.status not in (clarabel.SolverStatus.Solved,
                                 clarabel.SolverStatus.AlmostSolved):
            return QPSolution(None, None, int(result.iterations), status)
        x = np.array(result.x)
        z = np.array(result.z)
        duals = np.zeros(qp.m)
        duals[upper] += z[:upper.size]
        duals[lower] -= z[upper.size:]
        return QPSolution(x[:qp.n_y].reshape(qp.L, 7), float(result.obj_val),
                          int(result.iterations), status, x, duals)


class DAQPSolver:
    """DAQP's dual active-set method on an MPC window's QP, in place of the active-set rounds.

    The QP without slacks and terminal error (the rows hard, the goal an equality) is given
    to DAQP dense, the box rows as simple bounds, warm-started from the previous QP's active
    set (the shifted multipliers). Its solution is the window QP's where every multiplier is
    below the slack penalty (zero slacks optimal) and the goal's below the terminal penalty;
    otherwise, or where DAQP does not solve it, the window QP asks OSQP (None).

    Parameters
    ----------
    qp : WindowQP
    """

    def __init__(self, qp):
        self.qp = qp
        lay = qp.layout
        n_y = lay.n_y
        self._rows = np.zeros((lay.row_slack - n_y + (7 if qp.terminal else 0), n_y))
        self._dense = np.zeros((lay.row_slack, n_y))
        if qp.terminal:   # the equalities dY(L-1) = target
            self._rows[lay.row_slack - n_y:, n_y - 7:] = np.eye(7)
        band_row, col = np.divmod(lay.band_dst, n_y)
        self._h_rows, self._h_cols = col - 7 + band_row, col
        self._hessian = np.zeros((n_y, n_y))

    def solve(self, warm, rounds=None):
        """Solve the QP with DAQP, or return None to leave it to OSQP (``rounds`` unused)."""
        qp, lay = self.qp, self.qp.layout
        n_y, rows_end = lay.n_y, lay.row_slack
        H = self._hessian
        values = qp.p_values[lay.band_src]
        H[self._h_rows, self._h_cols] = values
        H[self._h_cols, self._h_rows] = values
        self._dense.reshape(-1)[lay.dense_dst] = qp.a_values[lay.dense_src]
        self._rows[:rows_end - n_y] = self._dense[n_y:]
        lower = np.maximum(qp.l_vec[:rows_end], -_DAQP_INF)
        upper = np.minimum(qp.u_vec[:rows_end], _DAQP_INF)
        sense = np.zeros(rows_end + (7 if qp.terminal else 0), dtype=np.intc)
        if qp.terminal:
            # rows on the last sample alone are implied by the goal (checked feasible)
            lower[lay.last_sample_rows] = -_DAQP_INF
            upper[lay.last_sample_rows] = _DAQP_INF
            target = qp.u_vec[lay.row_terminal:lay.row_terminal + 7]
            lower, upper = np.concatenate([lower, target]), np.concatenate([upper, target])
            sense[rows_end:] = _DAQP_EQUALITY
        grad = qp.grad.reshape(-1)
        start = None
        if warm is not None:
            start = np.zeros(sense.size)
            start[:rows_end] = warm[1][:rows_end]
        x, fval, flag, info = daqp.solve(H, grad, self._rows, upper, lower, sense,
                                         dual_start=start)
        if flag != _DAQP_SOLVED:
            return None
        lam = np.asarray(info['lam'])
        duals = _window_duals(qp, lam[:rows_end], lam[rows_end:] if qp.terminal else None)
        if duals is None:
            return None
        dy = np.asarray(x)
        full = np.zeros(qp.n)
        full[:n_y] = dy
        return QPSolution(dy.reshape(qp.L, 7), float(fval), 0, 'solved by DAQP', full, duals)
