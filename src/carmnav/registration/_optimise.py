"""Optimisers over the 6 scaled pose parameters: Levenberg-Marquardt on a residual, L-BFGS on a value, CMA-ES.

Each takes a batched objective: ``residual(X) -> (B, N)`` or ``cost(X) -> (B,)`` for parameters X (B, 6), so that
every finite-difference stencil or population is one batched render call.
"""

from __future__ import annotations

import numpy as np

__all__ = ["levenberg_marquardt", "lbfgs", "cma_es", "fd_jacobian"]


def _stencil(x: np.ndarray, h) -> np.ndarray:
    """(2n + 1, n): x, then x + h_i e_i, x - h_i e_i for i = 0..n-1 (h a scalar or (n,) steps)."""
    n = len(x)
    e = np.eye(n) * np.broadcast_to(np.asarray(h, dtype=float), (n,))
    return np.concatenate([x[None], (x + e[:, None, :] * np.array([1, -1])[None, :, None]).reshape(2 * n, n)])


def fd_jacobian(residual, x: np.ndarray, h, *, forward: bool = False, r0=None):
    """Residual r (N,) at x and its Jacobian J (N, n) by finite differences; h a scalar or (n,) steps.

    Central differences (one batch of 2n + 1 evaluations: 13 for the 6 pose parameters; error O(h^2)) by default;
    ``forward``: (r(x + h_i e_i) - r(x)) / h_i, one batch of n evaluations when the residual ``r0`` at x is given
    (else n + 1; error O(h))."""
    h = np.broadcast_to(np.asarray(h, dtype=float), (len(x),))
    if not forward:
        r = residual(_stencil(x, h))
        return r[0], ((r[1::2] - r[2::2]) / (2 * h[:, None])).T
    xs = x[None] + np.diag(h)
    if r0 is None:
        r = residual(np.concatenate([x[None], xs]))
        r0, rf = r[0], r[1:]
    else:
        rf = residual(xs)
    return r0, ((rf - r0[None]) / h[:, None]).T


def levenberg_marquardt(residual, x0, *, h, lower, upper, max_iterations: int = 20, tol: float = 0.02,
                        trace=None, label: str = "lm", final_jacobian: bool = True, forward: bool = False,
                        stop_on_small_rejected: bool = False, reuse_jacobian_at_tol: bool = False, jac0=None):
    """Minimise 0.5 |residual(x)|^2 from x0 (n,) inside [lower, upper] (n,) each.

    Each iteration: one batch for r and J (finite differences, step h), then three damped Gauss-Newton steps
    (damping lambda/10, lambda, 10 lambda) in one batch; the best one that lowers the cost is taken. Stops when
    the step taken is below ``tol`` (scaled units, mm) or nothing lowers the cost at high damping.

    forward : the Jacobians of the iterations by forward differences (n evaluations, the residual at x being known
        from the accepted step) instead of central ones (2n + 1); the Jacobian returned for the covariance is
        always a central one.
    stop_on_small_rejected : also stop when no step lowers the cost and the least damped one is below ``tol``
        (the optimum is within the tolerance: more damping only tries shorter steps).
    reuse_jacobian_at_tol : when the loop ends on an accepted step below ``tol``, return the (central) Jacobian
        the step was computed with, at the previous iterate less than ``tol`` away, instead of computing one at x
        (2n + 1 evaluations); the residual returned is still the one at x.
    jac0 : an approximate Jacobian at x0 (e.g. the previous round's at the same point, before the residual's model
        changed a little) to take the first steps with instead of a new one; at the first rejected step a new
        Jacobian replaces it, and it is never returned as the final one.

    Returns (x, cost, iterations, (J, r) at x for the covariance). The Jacobian at the final x is computed only
    when it is not known yet (after a last accepted step, or a forward one) and ``final_jacobian`` asks for it;
    else J is None (r is always the residual at x).
    """
    x = np.asarray(x0, dtype=float).copy()
    lam = 1e-2
    it = 0
    if jac0 is None:
        r, jac = fd_jacobian(residual, x, h, forward=forward)
        central = not forward
    else:
        r, jac, central = residual(x[None])[0], np.asarray(jac0, dtype=float), False
    approx = jac0 is not None  # jac is jac0 (not computed at x for this residual)
    cost = 0.5 * float(r @ r)
    for it in range(1, max_iterations + 1):
        g = jac.T @ r
        hess = jac.T @ jac
        d = np.diag(hess) + 1e-12
        steps = []
        for lm in (lam * 0.1, lam, lam * 10.0):
            try:
                dx = -np.linalg.solve(hess + lm * np.diag(d), g)
            except np.linalg.LinAlgError:
                dx = -g / (d * (1 + lm))
            steps.append(np.clip(x + dx, lower, upper))
        cand = np.array(steps)
        rc = residual(cand)
        costs = 0.5 * (rc * rc).sum(axis=1)
        k = int(np.argmin(costs))
        if trace is not None:
            trace.append({"stage": label, "iteration": it, "cost": float(min(cost, costs[k]))})
        if costs[k] < cost:
            step = float(np.linalg.norm(cand[k] - x))
            x = cand[k]
            cost = float(costs[k])
            jac_prev = jac
            r, jac = rc[k], None  # the Jacobian at the new x is not known yet
            lam = max((lam * 0.1, lam, lam * 10.0)[k] * 0.5, 1e-6)
            if step < tol and reuse_jacobian_at_tol and central:
                jac = jac_prev
                break
            if step < tol or it == max_iterations:
                break
            r, jac = fd_jacobian(residual, x, h, forward=forward, r0=r)
            central, approx = not forward, False
            cost = 0.5 * float(r @ r)
        else:
            if approx:  # the approximate Jacobian gave no descent: a real one at x, and the same damping again
                r, jac = fd_jacobian(residual, x, h, forward=forward, r0=r)
                central, approx = not forward, False
                continue
            if stop_on_small_rejected and float(np.linalg.norm(cand[0] - x)) < tol:
                break
            lam *= 100.0
            if lam > 1e4:
                break
    if final_jacobian and (jac is None or not central):
        r, jac = fd_jacobian(residual, x, h)
    elif not central:
        jac = None
    return x, 0.5 * float(r @ r), it, (jac, r)


def lbfgs(cost_fn, x0, *, h, lower, upper, max_iterations: int = 30, trace=None, label: str = "lbfgs"):
    """Minimise a scalar cost with L-BFGS-B and central-difference gradients (13 evaluations per call)."""
    from scipy.optimize import minimize

    def fun(x):
        c = cost_fn(_stencil(np.asarray(x, dtype=float), h))
        g = (c[1::2] - c[2::2]) / (2 * np.broadcast_to(np.asarray(h, dtype=float), (len(x),)))
        if trace is not None:
            trace.append({"stage": label, "iteration": len(trace), "cost": float(c[0])})
        return float(c[0]), g

    res = minimize(fun, np.asarray(x0, dtype=float), jac=True, method="L-BFGS-B",
                   bounds=list(zip(lower, upper, strict=True)),
                   options={"maxiter": max_iterations, "ftol": 1e-7, "gtol": 1e-9})
    return np.asarray(res.x), float(res.fun), int(res.nit)


def cma_es(cost_fn, x0, *, sigma0: float, lower, upper, generations: int = 12, population: int = 16, rng=None,
           trace=None, label: str = "cma-es"):
    """A (mu/mu_w, lambda) CMA-ES (Hansen's tutorial defaults) from x0 (6,) with step ``sigma0``; candidates are
    clipped to the bounds. One batched ``cost_fn`` call per generation. Returns (best x, best cost)."""
    rng = np.random.default_rng(rng)
    n = len(x0)
    lam = int(population)
    mu = lam // 2
    w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1.0 / (w @ w)
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, np.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chi_n = np.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    m = np.asarray(x0, dtype=float).copy()
    sigma = float(sigma0)
    cov = np.eye(n)
    pc = np.zeros(n)
    ps = np.zeros(n)
    best_x = m.copy()
    best_c = float(cost_fn(m[None])[0])
    for g in range(generations):
        evals, vecs = np.linalg.eigh(cov)
        dvec = np.sqrt(np.maximum(evals, 1e-20))
        z = rng.standard_normal((lam, n))
        y = (z * dvec) @ vecs.T
        xs = np.clip(m + sigma * y, lower, upper)
        y = (xs - m) / sigma
        c = cost_fn(xs)
        order = np.argsort(c)
        if c[order[0]] < best_c:
            best_c = float(c[order[0]])
            best_x = xs[order[0]].copy()
        if trace is not None:
            trace.append({"stage": label, "iteration": g + 1, "cost": best_c})
        yw = w @ y[order[:mu]]
        m = m + sigma * yw
        inv_sqrt = vecs @ np.diag(1 / dvec) @ vecs.T
        ps = (1 - cs) * ps + np.sqrt(cs * (2 - cs) * mueff) * (inv_sqrt @ yw)
        hsig = np.linalg.norm(ps) / np.sqrt(1 - (1 - cs) ** (2 * (g + 1))) / chi_n < 1.4 + 2 / (n + 1)
        pc = (1 - cc) * pc + hsig * np.sqrt(cc * (2 - cc) * mueff) * yw
        ymu = y[order[:mu]]
        cov = ((1 - c1 - cmu) * cov + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * cov)
               + cmu * (ymu.T * w) @ ymu)
        cov = 0.5 * (cov + cov.T)
        sigma *= np.exp((cs / damps) * (np.linalg.norm(ps) / chi_n - 1))
    return best_x, best_c
