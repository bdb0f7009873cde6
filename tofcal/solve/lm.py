"""Levenberg-Marquardt for block-arrow problems, and projection Jacobians.

Calibration problems have a block-arrow structure: a few *global* parameters (intrinsics,
extrinsics, a depth model) shared by every residual, and one small *local* block per view
(a board pose) that only that view's residuals depend on. :func:`solve_block_lm` exploits
it: the normal equations are reduced to the global parameters with a Schur complement
over the local blocks, so a solve costs O(n_views) small dense solves plus one
(n_global x n_global) solve per iteration, and the answer is the exact LM step (no
iterative inner solver).

Conventions (docs/conventions.md): residuals are *predicted - observed*; poses are
``(rvec, tvec)`` taking board points into the camera frame (``X_cam = R_cam_board X +
t_cam_board``), mm; pixels in the OpenCV centre convention.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

#: A residual block: (r (m,), J_global (m, n_global), J_local (m, n_local)).
Block = tuple[np.ndarray, np.ndarray, np.ndarray]
BlockFun = Callable[[np.ndarray, list[np.ndarray]], list[Block]]

LOSSES = ("linear", "huber", "soft_l1")


# --- projection -------------------------------------------------------------------------

def project_with_jacobian(points_obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
                          fx: float, fy: float, cx: float, cy: float,
                          dist: np.ndarray, *, lens_model: str = "opencv"
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Project board points through a pose and a camera, with the analytic Jacobian.

    points_obj : (N, 3) float, mm, in the board (object) frame.
    rvec, tvec : (3,) pose ``R_cam_board`` (Rodrigues) and ``t_cam_board`` (mm).
    dist : (n,) distortion of ``lens_model`` (OpenCV order, n <= 8; or fisheye k1..k4).
    Returns ``px`` (N, 2) and ``J`` (2N, 10 + n): rows x0, y0, x1, y1, ...; columns
    rvec (3), tvec (3), fx, fy, cx, cy, dist (n), as cv2.projectPoints lays them out.
    Computed by :func:`tofcal.solve._kernels.project_board` (checked against finite
    differences and cv2.projectPoints in tests/test_lm.py).
    """
    from ._kernels import project_board

    p = np.asarray(points_obj, dtype=np.float64).reshape(-1, 3)
    intr = np.concatenate([[fx, fy, cx, cy], np.asarray(dist, dtype=np.float64).ravel()])
    px, J_pose, J_intr = project_board(p, np.asarray(rvec, float).reshape(1, 3),
                                       np.asarray(tvec, float).reshape(1, 3), intr,
                                       lens_model=lens_model)
    return px, np.concatenate([J_pose, J_intr], axis=2).reshape(2 * len(p), -1)


# --- robust losses ----------------------------------------------------------------------

def loss_rho(z: np.ndarray, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """rho(z) and rho'(z) of a robust loss on z = (r / f_scale)^2 (scipy's definitions)."""
    if loss == "linear":
        return z, np.ones_like(z)
    if loss == "huber":
        big = z > 1.0
        sz = np.sqrt(np.where(big, z, 1.0))
        return np.where(big, 2.0 * sz - 1.0, z), np.where(big, 1.0 / sz, 1.0)
    if loss == "soft_l1":
        t = 1.0 + z
        return 2.0 * (np.sqrt(t) - 1.0), 1.0 / np.sqrt(t)
    raise ValueError(f"unknown loss {loss!r}; known: {', '.join(LOSSES)}")


def _weights_and_cost(r: np.ndarray, loss: str, f_scale: float, group: int):
    """Per-residual IRLS weights and the robust cost 0.5 * f^2 * sum rho(|r_g|^2 / f^2)."""
    if loss == "linear":
        return None, 0.5 * float(r @ r)
    rg = r.reshape(-1, group)
    z = np.sum(rg * rg, axis=1) / f_scale ** 2
    rho, drho = loss_rho(z, loss)
    return np.repeat(drho, group), 0.5 * f_scale ** 2 * float(np.sum(rho))


# --- the solver -------------------------------------------------------------------------

@dataclass
class LMResult:
    """Outcome of :func:`solve_block_lm`.

    x_global : (n_global,) all global parameters (fixed ones unchanged).
    x_locals : list of (n_local_i,) local blocks.
    cost : final cost (0.5 * sum of squared, or robust, residuals).
    converged : a convergence test was met (False: ran out of iterations).
    message : which test stopped it.
    blocks : the residual blocks at the solution.
    """

    x_global: np.ndarray
    x_locals: list[np.ndarray]
    cost: float
    n_iterations: int
    n_evaluations: int
    converged: bool
    message: str
    blocks: list[Block] = field(repr=False, default_factory=list)
    cost_history: list[float] = field(default_factory=list)


def _normal_equations(blocks: Sequence[Block], free: np.ndarray, loss: str, f_scale: float,
                      group: int):
    ng = int(free.sum())
    A = np.zeros((ng, ng))
    bg = np.zeros(ng)
    Us, Ws, bls = [], [], []
    cost = 0.0
    for r, Jg, Jl in blocks:
        Jg = Jg[:, free]
        w, c = _weights_and_cost(r, loss, f_scale, group)
        cost += c
        if w is None:
            Jgw, Jlw, rw = Jg, Jl, r
        else:
            Jgw, Jlw, rw = Jg * w[:, None], Jl * w[:, None], r * w
        A += Jgw.T @ Jg
        bg += Jgw.T @ r
        Us.append(Jlw.T @ Jl)
        Ws.append(Jgw.T @ Jl)
        bls.append(Jl.T @ rw)
    return A, bg, Us, Ws, bls, cost


def _block_cost(blocks: Sequence[Block], loss: str, f_scale: float, group: int) -> float:
    return sum(_weights_and_cost(r, loss, f_scale, group)[1] for r, _, _ in blocks)


def _damped_step(A, bg, Us, Ws, bls, lam: float):
    """Solve (J^T J + lam D) dx = -J^T r by a Schur complement over the local blocks."""
    ng = A.shape[0]

    def damp(M):
        d = np.diag(M).copy()
        d = np.maximum(d, 1e-12 * max(float(d.max(initial=0.0)), 1e-300))
        return M + np.diag(lam * d)

    S = damp(A) if ng else A
    rhs = -bg.copy()
    Uinv = []
    for U, W, bl in zip(Us, Ws, bls):
        Ui = np.linalg.inv(damp(U))
        Uinv.append(Ui)
        if ng:
            WUi = W @ Ui
            S = S - WUi @ W.T
            rhs = rhs + WUi @ bl
    dg = np.linalg.solve(S, rhs) if ng else np.zeros(0)
    dls = [Ui @ (-bl - W.T @ dg) for Ui, W, bl in zip(Uinv, Ws, bls)]
    return dg, dls


def solve_block_lm(fun: BlockFun, x_global: np.ndarray, x_locals: Sequence[np.ndarray], *,
                   free_global: np.ndarray | None = None, loss: str = "linear",
                   f_scale: float = 1.0, residual_group: int = 1, max_iterations: int = 100,
                   ftol: float = 1e-9, xtol: float = 1e-10, gtol: float = 1e-10,
                   lambda0: float = 1e-3) -> LMResult:
    """Minimize sum of (robust) squared residuals of a block-arrow problem by LM.

    fun(x_global, x_locals) -> list of blocks ``(r_i, J_global_i, J_local_i)``: block i
    holds the residuals (m_i,) that depend on the global parameters and on local block i
    only, with their Jacobians (m_i, n_global) and (m_i, len(x_locals[i])).
    free_global : (n_global,) bool, the global parameters to optimize (default all); the
    Jacobian columns of the others are ignored.
    loss : ``linear`` | ``huber`` | ``soft_l1`` applied to groups of ``residual_group``
    consecutive residuals (2 for (x, y) pixel pairs: rotation-invariant), with scale
    ``f_scale`` (residual units); solved by iteratively reweighted Gauss-Newton steps.
    Stops when the relative cost decrease < ftol, the relative step < xtol, or the
    scaled gradient < gtol; ``converged`` False when max_iterations ran out.
    The default ftol = 1e-9 leaves the parameters about 1e-3 standard errors from the
    minimum for a cost of N residuals (decrease 1e-9 * cost ~ 5e-10 N sigma^2), and stops
    the slow zig-zag of ill-conditioned problems (a 100x100 ToF with 20 corners per view
    decreased the cost by 3e-10..8e-10 per iteration for hundreds of iterations).
    """
    xg = np.asarray(x_global, dtype=float).copy()
    xl = [np.asarray(x, dtype=float).copy() for x in x_locals]
    free = np.ones(len(xg), bool) if free_global is None else np.asarray(free_global, bool)
    if free.shape != xg.shape:
        raise ValueError(f"free_global has shape {free.shape}, x_global {xg.shape}")
    blocks = fun(xg, xl)
    n_eval = 1
    lam = lambda0
    A, bg, Us, Ws, bls, cost = _normal_equations(blocks, free, loss, f_scale, residual_group)
    history = [cost]
    converged, message, it = False, "maximum number of iterations reached", 0
    for it in range(1, max_iterations + 1):
        grad = np.concatenate([bg] + bls) if (len(bg) or bls) else np.zeros(0)
        if grad.size == 0 or np.max(np.abs(grad)) <= gtol * max(1.0, cost):
            converged, message, it = True, "gradient below gtol", it - 1
            break
        accepted = False
        while lam < 1e16:
            try:
                dg, dls = _damped_step(A, bg, Us, Ws, bls, lam)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            xg_new = xg.copy()
            xg_new[free] += dg
            xl_new = [x + d for x, d in zip(xl, dls)]
            blocks_new = fun(xg_new, xl_new)
            n_eval += 1
            cost_new = _block_cost(blocks_new, loss, f_scale, residual_group)
            if np.isfinite(cost_new) and cost_new <= cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged, message = True, "no step decreases the cost (at a minimum)"
            break
        step = np.concatenate([dg] + dls)
        xnorm = np.linalg.norm(np.concatenate([xg[free]] + xl))
        decrease = cost - cost_new
        xg, xl, blocks = xg_new, xl_new, blocks_new
        A, bg, Us, Ws, bls, cost = _normal_equations(blocks, free, loss, f_scale, residual_group)
        history.append(cost)
        lam = max(lam / 10.0, 1e-15)
        if decrease <= ftol * max(cost, 1e-300):
            converged, message = True, "relative cost decrease below ftol"
            break
        if np.linalg.norm(step) <= xtol * (xnorm + xtol):
            converged, message = True, "relative step below xtol"
            break
    return LMResult(xg, xl, float(cost), it, n_eval, converged, message, blocks, history)


# --- covariance -------------------------------------------------------------------------

@dataclass
class BlockCovariance:
    """(J^T J)^-1 of a block-arrow problem, unscaled (multiply by sigma^2).

    global_cov : (n_free, n_free) over the free global parameters.
    local_covs : list of (n_local_i, n_local_i).
    cross : list of (n_free, n_local_i) global-local covariances.
    condition : condition number of the correlation-scaled reduced matrix (large = near
    singular: some parameter combination is poorly determined).
    singular : the reduced matrix could not be inverted (a pseudo-inverse was used).
    """

    global_cov: np.ndarray
    local_covs: list[np.ndarray]
    cross: list[np.ndarray]
    condition: float
    singular: bool


def block_covariance(blocks: Sequence[Block], *, free_global: np.ndarray | None = None
                     ) -> BlockCovariance:
    """Exact (J^T J)^-1 blocks via the Schur complement (undamped, unweighted)."""
    n_global = blocks[0][1].shape[1] if blocks else 0
    free = np.ones(n_global, bool) if free_global is None else np.asarray(free_global, bool)
    A, _, Us, Ws, _, _ = _normal_equations(
        [(np.zeros(len(r)), Jg, Jl) for r, Jg, Jl in blocks], free, "linear", 1.0, 1)
    Uinv = []
    S = A.copy()
    for U, W in zip(Us, Ws):
        Ui = np.linalg.pinv(U) if np.linalg.cond(U) > 1e14 else np.linalg.inv(U)
        Uinv.append(Ui)
        S -= W @ Ui @ W.T
    S = 0.5 * (S + S.T)
    singular = False
    if S.shape[0]:
        d = np.sqrt(np.maximum(np.diag(S), 1e-300))
        C = S / d[:, None] / d[None, :]
        ev = np.linalg.eigvalsh(C)
        condition = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
        if not np.isfinite(condition) or condition > 1e14:
            singular = True
            Cinv = np.linalg.pinv(C)
        else:
            Cinv = np.linalg.inv(C)
        Sg = Cinv / d[:, None] / d[None, :]
    else:
        condition, Sg = 1.0, S
    local, cross = [], []
    for Ui, W in zip(Uinv, Ws):
        X = Sg @ W @ Ui  # = -cross
        cross.append(-X)
        local.append(Ui + Ui @ W.T @ X)
    return BlockCovariance(Sg, local, cross, condition, singular)


def dense_jacobian(blocks: Sequence[Block], *, free_global: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Stack blocks into a dense (sum m_i,) residual and (sum m_i, n_free + sum n_l) Jacobian.

    Column order: free global parameters, then local block 0, 1, ... (for tests and for
    the scipy comparison in :func:`solve_scipy`).
    """
    n_global = blocks[0][1].shape[1]
    free = np.ones(n_global, bool) if free_global is None else np.asarray(free_global, bool)
    ng = int(free.sum())
    nls = [Jl.shape[1] for _, _, Jl in blocks]
    m = sum(len(r) for r, _, _ in blocks)
    J = np.zeros((m, ng + sum(nls)))
    r_all = np.zeros(m)
    row, col = 0, ng
    for (r, Jg, Jl), nl in zip(blocks, nls):
        k = len(r)
        r_all[row:row + k] = r
        J[row:row + k, :ng] = Jg[:, free]
        J[row:row + k, col:col + nl] = Jl
        row += k
        col += nl
    return r_all, J


def solve_scipy(fun: BlockFun, x_global: np.ndarray, x_locals: Sequence[np.ndarray], *,
                free_global: np.ndarray | None = None, method: str = "trf",
                sparse: bool = False, **kwargs) -> tuple[np.ndarray, list[np.ndarray], object]:
    """The same problem through scipy.optimize.least_squares (dense or sparse Jacobian).

    For comparison and benchmarks; :func:`solve_block_lm` is the production solver.
    Returns (x_global, x_locals, scipy OptimizeResult).
    """
    from scipy.optimize import least_squares
    from scipy.sparse import csr_matrix

    xg0 = np.asarray(x_global, float)
    free = np.ones(len(xg0), bool) if free_global is None else np.asarray(free_global, bool)
    sizes = [len(x) for x in x_locals]
    splits = np.cumsum(sizes)[:-1]
    cache: dict[str, object] = {}

    def unpack(z):
        xg = xg0.copy()
        xg[free] = z[: free.sum()]
        return xg, [np.array(a) for a in np.split(z[free.sum():], splits)]

    def evaluate(z):
        key = z.tobytes()
        if cache.get("key") != key:
            xg, xl = unpack(z)
            cache["key"], cache["val"] = key, dense_jacobian(fun(xg, xl), free_global=free)
        return cache["val"]

    z0 = np.concatenate([xg0[free]] + [np.asarray(x, float) for x in x_locals])
    if sparse:
        res = least_squares(lambda z: evaluate(z)[0], z0, jac=lambda z: csr_matrix(evaluate(z)[1]),
                            method="trf", tr_solver="lsmr", **kwargs)
    else:
        res = least_squares(lambda z: evaluate(z)[0], z0, jac=lambda z: evaluate(z)[1],
                            method=method, **kwargs)
    xg, xl = unpack(res.x)
    return xg, xl, res
