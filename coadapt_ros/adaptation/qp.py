"""The window QP: the convex model of one SQP iterate, assembled on a fixed layout.

At an iterate the QP in the step dY is::

    min  1/2 dY^T P dY + g^T dY + mu 1^T s (+ terminal_penalty 1^T e)
    s.t. the rows of :mod:`~coadapt_ros.adaptation.layout`, linearised at the iterate,

P the exact imitation and smoothness quadratics, the response terms' Gauss-Newton blocks
``J^T [H_E]_+ J`` and (with the previous multipliers) the obstacle spheres' curvature, kept
convex. :class:`WindowQP` fills the values of its layout; its solvers
(:mod:`~coadapt_ros.adaptation.qp_solvers`: the active-set rounds, then OSQP) solve it.
"""

import numpy as np
from scipy.linalg.lapack import dpbtrf

from coadapt_ros.adaptation.layout import MINUS_ONE, ONE, qp_layout
from coadapt_ros.adaptation.qp_solvers import (ActiveSetRounds, ClarabelSolver, DAQPSolver,
                                               OSQPSolver)


class WindowQP:
    """The QP of windows of L samples (one per length, terminal flag and body rows).

    Parameters
    ----------
    problem : Problem
    L : int
        Window samples.
    terminal : bool
        The window ends at the goal.
    body : bool
        Carry the body rows (``config.body_rows`` slots per sample); else it is exactly the
        tool-only QP.
    """

    def __init__(self, problem, L, terminal, body=False):
        self.problem = problem
        config = problem.config
        K = problem.K
        # dense 7x7 blocks carry the response model and the obstacle curvature terms
        dense_blocks = problem.model.active or K > 0
        self.layout = lay = qp_layout(L, terminal, K, bool(config.velocity_limits),
                                      bool(dense_blocks), config.body_rows if body else 0)
        self.L, self.terminal, self.body_slots = L, terminal, lay.body_slots
        self.n_y, self.n_s, self.n, self.m = lay.n_y, lay.n_s, lay.n, lay.m
        self.p_values = np.zeros(49 * L + 1)
        self.a_values = np.empty(lay.n_a_values)
        self.a_values[ONE], self.a_values[MINUS_ONE] = 1.0, -1.0
        # the smoothness term's diagonal
        self._smooth_diag = np.full((L, 1), 4.0 * problem.w_C)
        self._smooth_diag[-1] = 2.0 * problem.w_C
        self._band = np.zeros((8, self.n_y))
        self.q = np.zeros(self.n)
        self.l_vec = np.full(self.m, -np.inf)
        self.u_vec = np.full(self.m, np.inf)
        self.q[self.n_y:self.n_y + self.n_s] = config.penalty
        if terminal:
            self.q[self.n_y + self.n_s:] = config.terminal_penalty
        self.l_vec[lay.row_slack:lay.row_slack + self.n_s] = 0.0
        self._views()
        self._shift_maps = {}
        self.penalty_used = config.penalty
        self.grad = None
        self.slot_pairs = None   # the pairs (L, M) of the body slots last assembled
        self._chol = None
        self.solvers = []
        # the active-set rounds work on dense rows: for MPC windows, not the whole trajectory
        if config.mode == 'mpc' and config.active_set_rounds:
            rounds = DAQPSolver if config.window_qp_solver == 'daqp' else ActiveSetRounds
            self.solvers.append(rounds(self))
        if config.mode == 'whole' and config.whole_qp_solver == 'clarabel':
            self.solvers.append(ClarabelSolver(self))
        else:
            self.solvers.append(OSQPSolver(self))

    def _views(self):
        """Keep shaped views of the QP data that :meth:`assemble` writes in place.

        Writing through them (``out=`` arguments, ``view[:] = ...``) spares the temporaries
        and copies of ``vector[a:b] = array.ravel()``.
        """
        lay, L, K = self.layout, self.L, self.problem.K
        self._blocks = self.p_values[:49 * L].reshape(L, 7, 7)
        self._diag_view = np.einsum('tii->ti', self._blocks)   # the blocks' diagonals
        self._obstacle_rows = self.a_values[lay.first_obs:lay.first_tab].reshape(K, L, 7)
        self._table_rows = self.a_values[lay.first_tab:lay.first_body].reshape(L, 7)
        self._q_grad = self.q[:self.n_y].reshape(L, 7)
        self._box_lower = self.l_vec[:self.n_y].reshape(L, 7)
        self._box_upper = self.u_vec[:self.n_y].reshape(L, 7)
        self._obstacle_lower = self.l_vec[lay.row_obstacle:lay.row_table].reshape(K, L)
        if lay.velocity:
            velocity = slice(lay.row_velocity, lay.row_velocity + self.n_y)
            self._velocity_lower = self.l_vec[velocity].reshape(L, 7)
            self._velocity_upper = self.u_vec[velocity].reshape(L, 7)

    # ---------------------------------------------------------------- warm starts
    def cold_start(self):
        """Return a primal/dual warm start for a window without a previous solution.

        The duals are those of the optimum with every slack and terminal error at zero:
        ``-mu`` on the slack rows and ``+-terminal_penalty / 2`` on the terminal pair.
        """
        lay = self.layout
        y = np.zeros(self.m)
        y[lay.row_slack:lay.row_slack + self.n_s] = -self.penalty_used
        if self.terminal:
            half = 0.5 * self.problem.config.terminal_penalty
            y[lay.row_terminal:lay.row_terminal + 7] = half
            y[lay.row_terminal + 7:lay.row_terminal + 14] = -half
        return np.zeros(self.n), y

    def shift_warm(self, source, warm, shift):
        """Return the warm start of ``source``'s solution ``warm`` shifted by ``shift`` samples.

        Without a usable previous solution the duals start at their value for inactive
        constraints: ``-mu`` on the slack rows (the slack cost), zero elsewhere. Row blocks
        ``source`` lacks (the body rows of a whole-arm window) start inactive.
        """
        if warm is None or source.L != self.L or source.terminal != self.terminal:
            return self.cold_start()
        lay = self.layout
        y_new = np.zeros(self.m)
        y_new[lay.row_slack:lay.row_slack + self.n_s] = -self.penalty_used
        dst, src = self._shift_map(source.layout, shift)
        y_new[dst] = warm[1][src]
        return np.zeros(self.n), y_new  # dY = 0: the shifted iterate is the previous solution

    def _shift_map(self, source, shift):
        """Return (rows here, rows of the layout ``source``) that a shift by ``shift`` maps.

        Row blocks by sample move ``shift`` samples earlier (their last samples get none);
        blocks ``source`` lacks get none; the terminal rows map to themselves. (Cached per
        source layout and shift: every window of a run asks for the same few.)
        """
        key = (id(source), shift)
        found = self._shift_maps.get(key)
        if found is not None and found[0] is source:
            return found[1]
        lay = self.layout
        dst, src = [], []
        blocks = source.time_blocks()
        for name, (start, length, width) in lay.time_blocks().items():
            if name not in blocks:
                continue
            first = blocks[name][0]
            cut = shift * width
            dst.append(np.arange(start, start + length - cut))
            src.append(np.arange(first + cut, first + length))
        if self.terminal:
            dst.append(np.arange(lay.row_terminal, self.m))
            src.append(np.arange(source.row_terminal, source.m))
        rows = (np.concatenate(dst), np.concatenate(src))
        self._shift_maps[key] = (source, rows)
        return rows

    # ---------------------------------------------------------------- the model
    def assemble(self, lin, radius, mu, duals=None):
        """Fill the QP data (objective model, linearised constraints) at the iterate ``lin``.

        ``duals`` (OSQP layout, e.g. the previous QP's) add the obstacle constraints'
        curvature to the model, see :meth:`_obstacle_curvature`.
        """
        p, lay = self.problem, self.layout
        L, K, n_y = self.L, p.K, self.n_y
        Y = lin.Y
        self._chol = None   # the model changes: its factor is recomputed on demand
        blocks = self._blocks
        evaluation = lin.evaluation
        gauss_newton = lin.gauss_newton
        if gauss_newton is not None:  # Gauss-Newton: J^T [H_E]_+ J, convex task-space curvature
            blocks[:] = gauss_newton
        else:
            blocks[:] = 0.0
        self._diag_view += p.two_w_diag[lin.first:lin.first + L] + self._smooth_diag
        if p.guide is not None and not self.terminal:   # the modelled cost-to-go
            self._diag_view[-1] += 2.0 * p.config.guide_weight
        self.p_values[-1] = -2.0 * p.w_C
        self.grad = evaluation.grad
        self._q_grad[:] = evaluation.grad
        self.q[n_y:n_y + self.n_s] = mu
        self.penalty_used = mu
        # (written through (L, 7) views of the bound vectors: no temporaries to copy)
        span = slice(lin.first, lin.first + L)
        np.maximum(p.sample_lower[span] - Y, -radius, out=self._box_lower)
        np.minimum(p.sample_upper[span] - Y, radius, out=self._box_upper)
        if p.max_step is not None:
            steps = evaluation.steps
            limit = p.max_steps[lin.first:lin.first + L]
            np.subtract(-limit, steps, out=self._velocity_lower)
            np.subtract(limit, steps, out=self._velocity_upper)
        if K:
            dist, rows = lin.obstacle_dist, lin.obstacle_rows
            if dist.min() < 1e-9:   # a tool point on a centre: push it up
                diff = lin.tool[None, :, :] - p.centers[:, None, :]       # (K, L, 3)
                normal = diff / np.maximum(dist, 1e-9)[:, :, None]
                normal[dist < 1e-9] = (0.0, 0.0, 1.0)
                rows = np.einsum('kta,tai->kti', normal, lin.jac)
            self._obstacle_rows[:] = rows
            r = lay.row_obstacle
            np.subtract(p.clear_min[:, None], dist, out=self._obstacle_lower)
            if duals is not None:
                blocks += self._obstacle_curvature(lin, rows, dist, duals[r:r + K * L])
        self._table_rows[:] = lin.jac[:, 2, :]
        r = lay.row_table
        np.subtract(p.height_min, lin.tool[:, 2], out=self.l_vec[r:r + L])
        if self.body_slots:
            slots = lin.body_slots
            self.slot_pairs = slots.pairs
            self.a_values[lay.first_body:] = slots.rows.ravel()
            r = lay.row_body
            self.l_vec[r:r + lay.n_b] = slots.lower.ravel()
        if self.terminal:
            target = p.goal - Y[-1]
            r = lay.row_terminal
            self.u_vec[r:r + 7] = target
            self.l_vec[r + 7:r + 14] = target
        if (self.l_vec > self.u_vec).any():
            raise RuntimeError('QP bounds inconsistent (l > u); the iterate left the limits')

    def _obstacle_curvature(self, lin, rows, dist, obstacle_duals):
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
        floor = 0.9 * 2.0 * self.problem.w_diag[lin.first:lin.first + L].min(axis=1)
        scale = np.minimum(1.0, floor / np.maximum(norm, 1e-300))
        return curv * scale[:, None, None]

    def factor(self):
        """Return the banded Cholesky factor of the model's dY block of P (cached), or None."""
        if self._chol is None:
            lay = self.layout
            band = self._band   # every entry inside the matrix is rewritten; dpbtrf copies it
            band.reshape(-1)[lay.band_dst] = self.p_values[lay.band_src]
            chol, info = dpbtrf(band)
            self._chol = chol if info == 0 else False
        return self._chol if self._chol is not False else None

    # ---------------------------------------------------------------- solve
    def solve(self, lin, radius, mu, warm):
        """Assemble and solve the QP at ``lin``; return the solvers' ``QPSolution``.

        ``warm`` (x, duals) in OSQP's layout, or None. The solvers are tried in order (the
        active-set rounds, then OSQP); the first that decides answers.
        """
        duals = None if warm is None else warm[1]
        self.assemble(lin, radius, mu, duals)
        for solver in self.solvers:
            solution = solver.solve(warm)
            if solution is not None:
                return solution
        raise AssertionError('the last QP solver always answers')   # pragma: no cover
