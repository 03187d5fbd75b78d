"""Convergence certificates: when an accepted SQP iterate needs no confirming QP.

After an accepted step inside the trust region, the SQP of a window would normally solve one
more QP to see that it predicts no improvement. :func:`confirms_optimum` saves it where the
QP's multipliers already certify the new iterate: its Lagrangian gradient is small
(:func:`residual`), or weak duality bounds the next QP's improvement below the tolerance
(:func:`next_gain_bound`).
"""

import numpy as np
from scipy.linalg.lapack import dpbtrs

#: The duality bound uses the model just solved, not the one at the new iterate: only a
#: quarter of the convergence tolerance is trusted to it.
GAIN_MARGIN = 0.25


def body_terms(qp, candidate, duals):
    """Return the active body rows at ``candidate``: (samples, multipliers, rows, gaps) (P,).

    The pairs are those the QP's slots held (``qp.slot_pairs``), re-linearised at the new
    iterate; the multipliers are the QP's (<= 0 on an active lower bound). None without
    active body rows.
    """
    lay = qp.layout
    if not qp.body_slots:
        return None
    body = duals[lay.row_body:lay.row_slack].reshape(qp.L, qp.body_slots)
    samples, slots = np.nonzero(body)
    if not samples.size:
        return None
    rows, gaps = candidate.body_pairs(samples, qp.slot_pairs[samples, slots])
    return samples, body[samples, slots], rows, gaps


def residual(qp, candidate, duals, body=None):
    """Return grad_Y of the Lagrangian (L, 7) at ``candidate`` with the QP's multipliers.

    The QP is stationary for its model; re-evaluating the true gradient and the nonlinear
    constraint gradients at the new iterate with the same multipliers measures how far the
    new iterate is from a KKT point of the true window problem. ``qp`` is the
    :class:`~coadapt_ros.adaptation.qp.WindowQP` just solved, ``duals`` its multipliers,
    ``body`` the :func:`body_terms` of its active body rows.
    """
    p, lay = qp.problem, qp.layout
    L, K, n_y = qp.L, p.K, qp.n_y
    grad = candidate.evaluation.grad + duals[:n_y].reshape(L, 7)
    if p.max_step is not None:
        r = lay.row_velocity
        vel = duals[r:r + n_y].reshape(L, 7)
        grad += vel
        grad[:-1] -= vel[1:]
    if K:
        r = lay.row_obstacle
        grad += np.einsum('kt,kti->ti', duals[r:r + K * L].reshape(K, L),
                          candidate.obstacle_rows)
    r = lay.row_table
    grad += duals[r:r + L, None] * candidate.jac[:, 2, :]
    if qp.terminal:
        r = lay.row_terminal
        grad[-1] += duals[r:r + 7] + duals[r + 7:r + 14]
    if body is not None:   # a row moves its own sample and (segment rows) the one before
        samples, mult, rows, _ = body
        np.add.at(grad, samples, mult[:, None] * rows[:, 7:])
        before = samples > 0
        np.add.at(grad, samples[before] - 1, mult[before, None] * rows[before, :7])
    return grad


def confirms_optimum(qp, candidate, duals, kkt_limit, gain_tol):
    """Return True if the accepted iterate ``candidate`` needs no confirming QP.

    Either the Lagrangian gradient (QP multipliers) is below ``kkt_limit``, or
    :func:`next_gain_bound` is below ``GAIN_MARGIN * gain_tol``. This saves the confirming QP
    of most windows whose model is not exact (the response terms are not quadratic).
    """
    body = body_terms(qp, candidate, duals)
    gradient = residual(qp, candidate, duals, body)
    if float(abs(gradient).max()) <= kkt_limit:
        return True
    gain = next_gain_bound(qp, candidate, duals, gradient, body)
    return gain is not None and gain <= GAIN_MARGIN * gain_tol


def next_gain_bound(qp, candidate, duals, gradient, body=None):
    """Return an upper bound on the next QP's model improvement at ``candidate``, or None.

    Weak duality: for multipliers ``duals`` of the right sign, the next QP's optimum is at
    least the dual value, so its improvement is at most ``0.5 r^T P^-1 r + sum_i y_i b_i``, r
    the Lagrangian gradient ``gradient`` (L, 7) at ``candidate`` and b_i the active bound of
    row i there (slack rows add nothing: the slack multipliers absorb mu). P is the model just
    solved: exact where the model does not change with the iterate, a close stand-in
    otherwise, hence the margin in :func:`confirms_optimum`. The trust region is left out,
    which only loosens the bound. None for terminal windows and for multipliers beyond the
    slack penalty.
    """
    lay = qp.layout
    if qp.terminal or (duals[lay.row_obstacle:lay.row_slack] < -qp.penalty_used).any():
        return None
    chol = qp.factor()
    if chol is None:
        return None
    r = gradient.reshape(-1)
    gain = 0.5 * float(r @ dpbtrs(chol, r)[0])
    return gain + _dual_bound_terms(qp, candidate, duals, body)


def _dual_bound_terms(qp, candidate, duals, body=None):
    """Return sum_i y_i b_i over the rows before the slacks.

    b_i is row i's active bound at ``candidate`` in step coordinates (joint limits without
    the trust region).
    """
    p, lay = qp.problem, qp.layout
    n_y, L = qp.n_y, qp.L
    Y = candidate.Y.reshape(-1)
    box = duals[:n_y]
    span = slice(7 * candidate.first, 7 * candidate.first + n_y)
    total = float(box @ np.where(box > 0, p.sample_upper_flat[span] - Y,
                                 p.sample_lower_flat[span] - Y))
    if p.max_step is not None:
        r = lay.row_velocity
        vel = duals[r:r + n_y]
        steps = candidate.evaluation.steps   # cached with the merit
        limit = p.max_steps_flat[7 * candidate.first:7 * candidate.first + n_y]
        total += float(vel @ (np.where(vel > 0, limit, -limit) - steps.reshape(-1)))
    if p.K:
        r = lay.row_obstacle
        dist = candidate.obstacle_dist
        total += float(duals[r:r + p.K * L] @ (p.clear_min[:, None] - dist).reshape(-1))
    r = lay.row_table
    total += float(duals[r:r + L] @ (p.height_min - candidate.tool[:, 2]))
    if body is not None:   # body rows: row dY >= -gap
        total -= float(body[1] @ body[3])
    return total
