"""The one Levenberg-Marquardt of tofcal for block-arrow problems, its covariance, and
projection Jacobians.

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
from typing import Any, Callable, Sequence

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
    Computed by :func:`tofcal.projection.project_board` (checked against finite
    differences and cv2.projectPoints in tests/test_lm.py).
    """
    from ..projection import project_board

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


# --- the one LM core: block-arrow normal equations, exact Schur-complement steps ------------

@dataclass
class Normal:
    """``J^T J`` and ``J^T r`` of a weighted problem in block-arrow form (ns shared
    parameters, V local blocks of k parameters each: a board pose per view, k = 6).

    A : (ns, ns) shared x shared; W : (V, ns, k) shared x local block v; U : (V, k, k)
    local x local of block v (local blocks of different views do not couple);
    g : (ns,) and gp : (V, k) the gradient ``J^T r``; r : (m,) the weighted residuals
    (what ``cost`` is computed from, unless ``robust_cost`` is given: IRLS).
    """

    A: np.ndarray
    W: np.ndarray
    U: np.ndarray
    g: np.ndarray
    gp: np.ndarray
    r: np.ndarray
    robust_cost: float | None = None

    @property
    def cost(self) -> float:
        return 0.5 * float(self.r @ self.r) if self.robust_cost is None else self.robust_cost

    @property
    def k(self) -> int:
        return int(self.U.shape[1]) if self.U.ndim == 3 and len(self.U) else 0

    def scales(self) -> tuple[np.ndarray, np.ndarray]:
        """Column norms of J, (ns,) and (V, k), zeros replaced by 1 (Marquardt scaling)."""
        dg = np.sqrt(np.diag(self.A)).copy()
        dp = np.sqrt(np.diagonal(self.U, axis1=1, axis2=2)).copy()
        dg[dg == 0] = 1.0
        dp[dp == 0] = 1.0
        return dg, dp

    def full_matrix(self) -> np.ndarray:
        """The whole (n, n) ``J^T J`` (n = ns + k V), for diagnostics (condition number)."""
        ns, V, k = len(self.A), len(self.U), self.k
        M = np.zeros((ns + k * V, ns + k * V))
        M[:ns, :ns] = self.A
        for v in range(V):
            c = slice(ns + k * v, ns + k * v + k)
            M[:ns, c] = self.W[v]
            M[c, :ns] = self.W[v].T
            M[c, c] = self.U[v]
        return M


def _normalized(ne: Normal):
    """The column-normalized blocks (correlation-like scaling) and the scales."""
    dg, dp = ne.scales()
    As = ne.A / np.outer(dg, dg)
    Ws = ne.W / dg[None, :, None] / dp[:, None, :]
    Us = ne.U / dp[:, :, None] / dp[:, None, :]
    return As, Ws, Us, ne.g / dg, ne.gp / dp, dg, dp


def _schur_solve(As: np.ndarray, Ws: np.ndarray, Us: np.ndarray, bg: np.ndarray, bp: np.ndarray):
    """Solve [[As, Ws], [Ws^T, blockdiag(Us)]] [x; y] = [bg; bp] (shapes as in Normal) by
    eliminating the local blocks; LinAlgError when a block or the reduced system is singular."""
    ns = len(As)
    if len(Us):
        UiWt = np.linalg.solve(Us, Ws.transpose(0, 2, 1))  # (V, k, ns)
        Uib = np.linalg.solve(Us, bp[:, :, None])[:, :, 0]  # (V, k)
        S = As - np.einsum("vgk,vkh->gh", Ws, UiWt)
        rhs = bg - np.einsum("vgk,vk->g", Ws, Uib)
    else:
        UiWt, Uib, S, rhs = np.zeros((0, bp.shape[1] if bp.ndim == 2 else 0, ns)), bp, As, bg
    x = np.linalg.solve(S, rhs) if ns else np.zeros(0)
    y = Uib - np.einsum("vkg,g->vk", UiWt, x) if len(Us) else Uib
    return x, y


@dataclass
class LMInfo:
    iterations: int
    cost: float
    initial_cost: float
    converged: bool
    message: str
    n_evaluations: int = 0
    cost_history: list[float] = field(default_factory=list)


def levenberg_marquardt(cost: Callable[[Any], tuple[float, Any]], normal: Callable[[Any, Any], Normal],
                        step: Callable[[Any, np.ndarray, np.ndarray], Any], x0: Any, *, n_params: int,
                        max_iterations: int = 100, ftol: float = 1e-12, xtol: float = 1e-10,
                        gtol: float = 0.0, lambda0: float = 1e-3, lambda_max: float = 1e12,
                        lambda_min: float = 1e-12) -> tuple[Any, LMInfo]:
    """The one Levenberg-Marquardt of tofcal (single camera, stereo and rig solves).

    cost(x) -> (cost, cache): the cost of a candidate (and anything ``normal`` can reuse);
    normal(x, cache) -> Normal at an accepted x; step(x, d_shared (ns,), d_local (V, k)) ->
    the moved x (rotations on the manifold, held parameters untouched). Each iteration
    solves ``(D^-1 J^T J D^-1 + lam I) s = -D^-1 J^T r`` exactly by the Schur complement
    over the local blocks (D the column norms of J: Marquardt's scaling) for the step
    ``D^-1 s``; a step that does not lower the cost is retried with 10x lam. Stops when the
    cost decrease < ``ftol`` x cost, |s| < ``xtol`` (1 + sqrt(n_params)), the scaled
    gradient max |D^-1 g| <= ``gtol`` max(1, cost) (0: off), or no damping lowers the cost
    (at a minimum to working precision); ``converged`` False when max_iterations ran out.
    """
    c0, cache = cost(x0)
    ne = normal(x0, cache)
    c = ne.cost
    lam = lambda0
    x = x0
    n_eval, history = 1, [c]
    for it in range(1, max_iterations + 1):
        As, Ws, Us, gs, gps, dg, dp = _normalized(ne)
        if gtol > 0 and max(np.max(np.abs(gs), initial=0.0), np.max(np.abs(gps), initial=0.0)) <= gtol * max(1.0, c):
            return x, LMInfo(it - 1, c, history[0], True, "gradient below gtol", n_eval, history)
        eye_g, eye_p = np.eye(len(As)), np.eye(Us.shape[1]) if Us.ndim == 3 and len(Us) else None
        accepted = False
        while lam < lambda_max:
            try:
                xs, ys = _schur_solve(As + lam * eye_g, Ws, Us + lam * eye_p if eye_p is not None else Us, -gs, -gps)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            cand = step(x, xs / dg, ys / dp)
            c_new, cache_new = cost(cand)
            n_eval += 1
            if np.isfinite(c_new) and c_new <= c:
                accepted = True
                break
            lam *= 10
        if not accepted:  # no decrease possible at any damping: at a minimum to working precision
            return x, LMInfo(it, c, history[0], True, "no further decrease", n_eval, history)
        decrease = c - c_new
        x, c = cand, c_new
        history.append(c)
        lam = max(lam / 10, lambda_min)
        small_step = np.linalg.norm(np.concatenate([xs, ys.ravel()])) < xtol * (1.0 + np.sqrt(n_params))
        if decrease <= ftol * max(c, 1e-300) or small_step:
            return x, LMInfo(it, c, history[0], True, "converged", n_eval, history)
        ne = normal(x, cache_new)
    return x, LMInfo(max_iterations, c, history[0], False, f"no convergence after {max_iterations} iterations",
                     n_eval, history)


@dataclass
class Covariance:
    """``(J^T J)^-1`` in blocks (unscaled: multiply by the variance factor), ns shared.

    shared : (ns, ns); cross : (V, ns, k) shared x local block v; poses : (V, k, k).
    ``full()`` gives the whole (n, n) matrix in column order (local-local couplings between
    views included). condition : of the correlation-scaled reduced (Schur) matrix (large:
    some combination of parameters is poorly determined); singular : it could not be
    inverted and a pseudo-inverse was used.
    """

    shared: np.ndarray
    cross: np.ndarray
    poses: np.ndarray
    _parts: tuple | None = None  # (Si, B, Ui, dg, dp) of the Schur inverse
    _full: np.ndarray | None = None
    condition: float = 1.0
    singular: bool = False

    def view_block(self, v: int) -> np.ndarray:
        """(ns + k, ns + k) covariance of the shared parameters and local block v."""
        return np.block([[self.shared, self.cross[v]], [self.cross[v].T, self.poses[v]]])

    def full(self) -> np.ndarray:
        if self._full is not None:
            return self._full
        Si, B, Ui, dg, dp = self._parts
        ns, V = len(Si), len(Ui)
        k = Ui.shape[1] if V else 0
        Bf = B.transpose(1, 0, 2).reshape(ns, k * V)
        C = np.zeros((ns + k * V, ns + k * V))
        C[:ns, :ns] = Si
        C[:ns, ns:] = -Si @ Bf
        C[ns:, :ns] = C[:ns, ns:].T
        C[ns:, ns:] = Bf.T @ Si @ Bf
        for v in range(V):
            c = slice(ns + k * v, ns + k * v + k)
            C[c, c] += Ui[v]
        d = np.concatenate([dg, dp.ravel()])
        return C / np.outer(d, d)

    @classmethod
    def from_full(cls, C: np.ndarray, n_shared: int, n_views: int, k: int = 6) -> "Covariance":
        ns = n_shared
        cross = np.stack([C[:ns, ns + k * v:ns + k * v + k] for v in range(n_views)]) if n_views \
            else np.zeros((0, ns, k))
        poses = np.stack([C[ns + k * v:ns + k * v + k, ns + k * v:ns + k * v + k] for v in range(n_views)]) \
            if n_views else np.zeros((0, k, k))
        return cls(C[:ns, :ns], cross, poses, None, C)


def covariance(ne: Normal, *, pinv_if_singular: bool = False) -> Covariance:
    """``(J^T J)^-1`` by the Schur complement on the column-normalized blocks.

    The shared block is the inverse of the reduced (Schur) matrix. A singular local block
    or reduced matrix raises np.linalg.LinAlgError, or with ``pinv_if_singular`` is
    pseudo-inverted (condition above 1e14) and flagged ``singular``.
    """
    As, Ws, Us, _, _, dg, dp = _normalized(ne)
    ns, V = len(As), len(Us)
    k = Us.shape[1] if V else 0
    if V:
        if pinv_if_singular:
            Ui = np.stack([np.linalg.pinv(U) if np.linalg.cond(U) > 1e14 else np.linalg.inv(U) for U in Us])
        else:
            Ui = np.linalg.inv(Us)
    else:
        Ui = np.zeros((0, k, k))
    B = Ws @ Ui  # (V, ns, k)
    S = As - np.einsum("vgk,vhk->gh", B, Ws) if V else As
    S = 0.5 * (S + S.T)
    condition, singular = 1.0, False
    if ns:
        d = np.sqrt(np.maximum(np.diag(S), 1e-300))
        ev = np.linalg.eigvalsh(S / d[:, None] / d[None, :])
        condition = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
        if pinv_if_singular and (not np.isfinite(condition) or condition > 1e14):
            singular = True
            Si = np.linalg.pinv(S)
        else:
            Si = np.linalg.inv(S)
    else:
        Si = np.zeros((0, 0))
    SiB = Si @ B  # (V, ns, k)
    cross = -SiB / dg[None, :, None] / dp[:, None, :]
    poses = (Ui + np.einsum("vgk,vgl->vkl", B, SiB)) / dp[:, :, None] / dp[:, None, :]
    return Covariance(Si / np.outer(dg, dg), cross, poses, (Si, B, Ui, dg, dp), None, condition, singular)


# --- the block-function interface (single-camera calibration) --------------------------------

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


def _block_normal(blocks: Sequence[Block], free: np.ndarray, loss: str, f_scale: float, group: int) -> Normal:
    """The Normal of a list of blocks (IRLS weights and the robust cost for a robust loss)."""
    ng = int(free.sum())
    V = len(blocks)
    k = blocks[0][2].shape[1] if V else 0
    if any(Jl.shape[1] != k for _, _, Jl in blocks):
        raise ValueError("every local block must have the same size")
    A, g = np.zeros((ng, ng)), np.zeros(ng)
    W, U, gp = np.zeros((V, ng, k)), np.zeros((V, k, k)), np.zeros((V, k))
    cost = 0.0
    rs = []
    for v, (r, Jg, Jl) in enumerate(blocks):
        Jg = Jg[:, free]
        w, c = _weights_and_cost(r, loss, f_scale, group)
        cost += c
        rs.append(r)
        if w is None:
            Jgw, Jlw, rw = Jg, Jl, r
        else:
            Jgw, Jlw, rw = Jg * w[:, None], Jl * w[:, None], r * w
        A += Jgw.T @ Jg
        g += Jgw.T @ r
        W[v] = Jgw.T @ Jl
        U[v] = Jlw.T @ Jl
        gp[v] = Jl.T @ rw
    return Normal(A, W, U, g, gp, np.concatenate(rs) if rs else np.zeros(0), robust_cost=cost)


def _block_cost(blocks: Sequence[Block], loss: str, f_scale: float, group: int) -> float:
    return sum(_weights_and_cost(r, loss, f_scale, group)[1] for r, _, _ in blocks)


def solve_block_lm(fun: BlockFun, x_global: np.ndarray, x_locals: Sequence[np.ndarray], *,
                   free_global: np.ndarray | None = None, loss: str = "linear",
                   f_scale: float = 1.0, residual_group: int = 1, max_iterations: int = 100,
                   ftol: float = 1e-9, xtol: float = 1e-10, gtol: float = 1e-10,
                   lambda0: float = 1e-3) -> LMResult:
    """Minimize the sum of (robust) squared residuals of a block-arrow problem given as
    residual blocks, by :func:`levenberg_marquardt` (the one LM core).

    fun(x_global, x_locals) -> list of blocks ``(r_i, J_global_i, J_local_i)``: block i
    holds the residuals (m_i,) that depend on the global parameters and on local block i
    only, with their Jacobians (m_i, n_global) and (m_i, len(x_locals[i])); every local
    block has the same size.
    free_global : (n_global,) bool, the global parameters to optimize (default all); the
    Jacobian columns of the others are ignored.
    loss : ``linear`` | ``huber`` | ``soft_l1`` applied to groups of ``residual_group``
    consecutive residuals (2 for (x, y) pixel pairs: rotation-invariant), with scale
    ``f_scale`` (residual units); solved by iteratively reweighted Gauss-Newton steps.
    The default ftol = 1e-9 leaves the parameters about 1e-3 standard errors from the
    minimum for a cost of N residuals (decrease 1e-9 * cost ~ 5e-10 N sigma^2), and stops
    the slow zig-zag of ill-conditioned problems (a 100x100 ToF with 20 corners per view
    decreased the cost by 3e-10..8e-10 per iteration for hundreds of iterations).
    """
    xg0 = np.asarray(x_global, dtype=float).copy()
    xl0 = [np.asarray(x, dtype=float).copy() for x in x_locals]
    free = np.ones(len(xg0), bool) if free_global is None else np.asarray(free_global, bool)
    if free.shape != xg0.shape:
        raise ValueError(f"free_global has shape {free.shape}, x_global {xg0.shape}")
    n_params = int(free.sum()) + sum(len(x) for x in xl0)

    def cost(x):
        blocks = fun(*x)
        return _block_cost(blocks, loss, f_scale, residual_group), blocks

    def normal(x, blocks):
        return _block_normal(blocks if blocks is not None else fun(*x), free, loss, f_scale, residual_group)

    def step(x, dg, dls):
        xg, xl = x
        xg_new = xg.copy()
        xg_new[free] += dg
        return xg_new, [a + d for a, d in zip(xl, dls)]

    (xg, xl), info = levenberg_marquardt(cost, normal, step, (xg0, xl0), n_params=n_params,
                                         max_iterations=max_iterations, ftol=ftol, xtol=xtol, gtol=gtol,
                                         lambda0=lambda0, lambda_max=1e16, lambda_min=1e-15)
    blocks = fun(xg, xl)
    return LMResult(xg, xl, float(info.cost), info.iterations, info.n_evaluations + 1, info.converged,
                    info.message, blocks, info.cost_history)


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
    """Exact (J^T J)^-1 blocks via the Schur complement (undamped, unweighted): the one
    covariance (:func:`covariance`) on the blocks' normal equations."""
    n_global = blocks[0][1].shape[1] if blocks else 0
    free = np.ones(n_global, bool) if free_global is None else np.asarray(free_global, bool)
    ne = _block_normal([(np.zeros(len(r)), Jg, Jl) for r, Jg, Jl in blocks], free, "linear", 1.0, 1)
    cov = covariance(ne, pinv_if_singular=True)
    return BlockCovariance(cov.shared, list(cov.poses), list(cov.cross), cov.condition, cov.singular)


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
