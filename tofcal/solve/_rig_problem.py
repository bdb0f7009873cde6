"""The joint N-camera least-squares problem: state, residual blocks, analytic Jacobian, LM.

Private to tofcal.solve.rig. Parameters (docs/conventions.md for the frames):

- every camera's intrinsics ``[fx, fy, cx, cy, dist...]`` (each entry free or fixed), its
  lens model from tofcal.projection;
- every camera's pose in the reference camera frame, ``R_ref_cam, t_ref_cam_mm``
  (``X_ref = R_ref_cam @ X_cam + t_ref_cam``; the reference camera's is the identity, held);
- each ToF camera's depth correction parameters (tofcal.solve.depth_model);
- one board pose per view in the reference frame, ``R_ref_board, t_ref_board_mm``.

Rotations are updated on the manifold, ``R <- exp([w]x) R``, so the Jacobian columns of a
rotation are the left-perturbation tangent ``w`` (radians). Residuals are *predicted minus
observed*, each block multiplied by its weight (1 / noise sigma). The blocks, in row order:
one reprojection block per camera (key: the camera name; px), then one depth block per
ToF camera with depth samples (key ``<name>.depth``): the depth the sensor should report
for the board plane along the pixel's ray minus the measured depth (mm).

Every residual depends on the *shared* parameters (intrinsics, extrinsics, depth models:
the first ``Layout.n_shared`` columns) and on its own view's pose only, so ``J^T J`` is a
block arrow: shared x shared (dense), one 6 x 6 block per view and the shared x pose
couplings. :func:`normal_equations` accumulates these blocks from the Jacobian of a few
views at a time (:func:`pieces`, at most ~``CHUNK_ROWS`` rows), so the full Jacobian is
never held. The LM step is solved exactly with a Schur complement over the poses, with
Marquardt damping on the column-normalized system: no iterative inner solver
(CALIBRATION-NOTES: lsmr stalls). The covariance (:func:`covariance`) and the leverages
(:func:`leverages`) come from the same blocks. :func:`evaluate` builds the whole sparse
Jacobian, for tests. With two cameras (colour reference + ToF) this is exactly the joint
RGB-ToF problem of ``tofcal calibrate stereo``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from .. import projection as K
from ..depth_model import DepthCorrection
from .lm import Covariance, LMInfo, Normal, levenberg_marquardt
from .lm import covariance as covariance  # the problem's covariance is the one of tofcal.solve.lm

_BLAS: list | None = None


def _openblas_libs() -> list:
    """The OpenBLAS copies loaded by numpy / scipy (best effort; empty when not found)."""
    global _BLAS
    if _BLAS is None:
        import ctypes

        _BLAS = []
        try:
            with open("/proc/self/maps", encoding="ascii", errors="replace") as f:
                paths = sorted({ln.split()[-1] for ln in f if "openblas" in ln and ln.split()[-1].startswith("/")})
        except OSError:
            paths = []
        for p in paths:
            try:
                lib = ctypes.CDLL(p)
            except OSError:
                continue
            for base in ("scipy_openblas_", "openblas_"):
                for suffix in ("64_", ""):
                    get = getattr(lib, f"{base}get_num_threads{suffix}", None)
                    put = getattr(lib, f"{base}set_num_threads{suffix}", None)
                    if get is not None and put is not None:
                        _BLAS.append((get, put))
                        break
                else:
                    continue
                break
    return _BLAS


class single_thread_blas:
    """Context manager: OpenBLAS on one thread (the systems here are a few hundred square;
    on a loaded machine OpenBLAS threads make a 150x150 solve 100x slower)."""

    def __enter__(self):
        self._saved = []
        for get, put in _openblas_libs():
            self._saved.append((put, int(get())))
            put(1)
        return self

    def __exit__(self, *exc):
        for put, n in self._saved:
            put(n)
        return False

@dataclass
class State:
    """The parameters. C cameras, V views.

    intr : per camera (4 + n_c,) intrinsics; R_ref_cam (C, 3, 3), t_ref_cam_mm (C, 3);
    dm : per camera (P_c,) depth-correction parameters (empty for colour cameras);
    R_ref_board (V, 3, 3), t_ref_board_mm (V, 3).
    """

    intr: list[np.ndarray]
    R_ref_cam: np.ndarray
    t_ref_cam_mm: np.ndarray
    dm: list[np.ndarray]
    R_ref_board: np.ndarray
    t_ref_board_mm: np.ndarray

    def copy(self) -> "State":
        return State([a.copy() for a in self.intr], self.R_ref_cam.copy(), self.t_ref_cam_mm.copy(),
                     [a.copy() for a in self.dm], self.R_ref_board.copy(), self.t_ref_board_mm.copy())


@dataclass
class Layout:
    """Column index of every state entry in the parameter vector (-1: held fixed).

    Column order: every camera's intrinsics (camera order), every camera's extrinsics
    (w then t), every camera's depth parameters, then the board poses (6 per view).
    """

    intr_cols: list[np.ndarray]
    ext_cols: np.ndarray  # (C, 6)
    dm_cols: list[np.ndarray]
    pose_cols: np.ndarray  # (V, 6)
    n: int
    names: list[str] = field(default_factory=list)

    @property
    def n_shared(self) -> int:
        """Number of free shared parameters: columns 0 .. n_shared - 1 (the poses follow,
        view v in columns ``n_shared + 6 v .. + 5``, by construction in :meth:`build`)."""
        return self.n - int(self.pose_cols.size)

    @classmethod
    def build(cls, *, cameras: list[str], intr_free: list[np.ndarray], intr_names: list[list[str]],
              ext_free: list[bool], dm_free: list[np.ndarray], dm_names: list[list[str]],
              n_views: int) -> "Layout":
        names: list[str] = []
        k = 0

        def take(mask: np.ndarray, labels: list[str]) -> np.ndarray:
            nonlocal k
            cols = -np.ones(len(mask), int)
            for i, free in enumerate(mask):
                if free:
                    cols[i] = k
                    names.append(labels[i])
                    k += 1
            return cols

        intr = [take(np.asarray(m, bool), [f"{c}.{n}" for n in nm])
                for c, m, nm in zip(cameras, intr_free, intr_names)]
        ext = np.stack([take(np.full(6, bool(f)), [f"{c}.ext.{a}" for a in ("wx", "wy", "wz", "tx", "ty", "tz")])
                        for c, f in zip(cameras, ext_free)]) if cameras else np.zeros((0, 6), int)
        dm = [take(np.asarray(m, bool), [f"{c}.depth.{n}" for n in nm])
              for c, m, nm in zip(cameras, dm_free, dm_names)]
        poses = np.stack([take(np.ones(6, bool), [f"pose{v}.{c}" for c in ("wx", "wy", "wz", "tx", "ty", "tz")])
                          for v in range(n_views)]) if n_views else np.zeros((0, 6), int)
        return cls(intr, ext, dm, poses, k, names)

    def apply(self, st: State, delta: np.ndarray) -> State:
        """The state moved by the parameter step ``delta`` (rotations on the manifold)."""
        out = st.copy()

        def pick(cols: np.ndarray) -> np.ndarray:
            return np.where(cols >= 0, delta[np.maximum(cols, 0)], 0.0)

        out.intr = [a + pick(c) for a, c in zip(st.intr, self.intr_cols)]
        if len(st.R_ref_cam):
            e = pick(self.ext_cols.reshape(-1)).reshape(-1, 6)
            moved = np.any(e != 0, axis=1)
            if moved.any():  # a held camera (the reference) keeps its matrix bit for bit
                out.R_ref_cam[moved] = Rotation.from_rotvec(e[moved, :3]).as_matrix() @ st.R_ref_cam[moved]
            out.t_ref_cam_mm = st.t_ref_cam_mm + e[:, 3:]
        out.dm = [a + pick(c) for a, c in zip(st.dm, self.dm_cols)]
        if len(st.R_ref_board):
            p = pick(self.pose_cols.reshape(-1)).reshape(-1, 6)
            out.R_ref_board = Rotation.from_rotvec(p[:, :3]).as_matrix() @ st.R_ref_board
            out.t_ref_board_mm = st.t_ref_board_mm + p[:, 3:]
        return out


@dataclass
class Reproj:
    """Board-point observations of one camera: board points X (M, 3) mm, observed px
    uv (M, 2), view index vi (M,)."""

    X: np.ndarray
    uv: np.ndarray
    vi: np.ndarray

    @classmethod
    def empty(cls) -> "Reproj":
        return cls(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, int))

    def keep(self, mask: np.ndarray) -> "Reproj":
        return Reproj(self.X[mask], self.uv[mask], self.vi[mask])


@dataclass
class DepthObs:
    """Depth samples of one ToF camera: pixels pix (M, 2), measured depth meas (M,) mm of
    the kind ``depth_kind`` ("z" | "radial"), view index vi (M,), the correction model and
    the pixels scaled to the image, pix_n (M, 2) (tofcal.depth_model.normalized_pixel: the
    pixel-position models' input)."""

    pix: np.ndarray
    meas: np.ndarray
    vi: np.ndarray
    depth_kind: str
    model: DepthCorrection
    w: np.ndarray | None = None  # (M,) per-sample weights (a confidence map), None = 1
    pix_n: np.ndarray | None = None
    _rays: dict = field(default_factory=dict, repr=False, compare=False)

    def keep(self, mask: np.ndarray) -> "DepthObs":
        return DepthObs(self.pix[mask], self.meas[mask], self.vi[mask], self.depth_kind, self.model,
                        None if self.w is None else self.w[mask], None if self.pix_n is None else self.pix_n[mask])

    def corrected(self, params: np.ndarray) -> np.ndarray:
        """(M,) corrected depth, mm, of every sample."""
        return self.model.apply(params, self.meas, pix_n=self.pix_n)

    def undistorted(self, intr: np.ndarray, idx: np.ndarray, lens_model: str) -> np.ndarray:
        """Undistorted normalized coordinates (len(idx), 2) of the samples ``idx`` with the
        intrinsics ``intr``, remembered for the last intrinsics seen (the solve evaluates
        each accepted state twice: its cost, then its Jacobian)."""
        c = self._rays
        key = np.asarray(intr, float).tobytes()
        if c.get("pix") is not self.pix or c.get("key") != key:
            c.clear()
            c.update(pix=self.pix, key=key, xy=np.empty((len(self.pix), 2)), done=np.zeros(len(self.pix), bool))
        todo = idx[~c["done"][idx]]
        if len(todo):
            c["xy"][todo] = K.undistort(self.pix[todo], intr, lens_model=lens_model)
            c["done"][todo] = True
        return c["xy"][idx]


@dataclass
class Data:
    """All observations: per camera (camera order) its reprojection observations and, for a
    ToF camera with depth residuals, its depth samples (None otherwise)."""

    cameras: list[str]
    lens_models: list[str]
    reproj: list[Reproj]
    depth: list[DepthObs | None]

    def blocks(self) -> list[tuple[str, str, int]]:
        """(block key, "reproj" | "depth", camera index) in row order."""
        out = [(c, "reproj", i) for i, c in enumerate(self.cameras)]
        out += [(f"{c}.depth", "depth", i) for i, c in enumerate(self.cameras) if self.depth[i] is not None]
        return out

    def block_obs(self, kind: str, ci: int):
        return self.reproj[ci] if kind == "reproj" else self.depth[ci]

    @property
    def n_rows(self) -> list[int]:
        """Residual rows of each block of :meth:`blocks`."""
        return [2 * len(self.reproj[ci].vi) if kind == "reproj" else len(self.depth[ci].vi)
                for _, kind, ci in self.blocks()]

    def offsets(self) -> dict[str, int]:
        """First row of each block in the residual vector."""
        out, a = {}, 0
        for (key, _, _), n in zip(self.blocks(), self.n_rows):
            out[key] = a
            a += n
        return out


#: Rows of Jacobian computed at once: whole views are grouped up to about this many rows
#: (one view's rows are never split), so a piece holds ~CHUNK_ROWS x (n_shared + 6) floats.
#: Residuals alone (no Jacobian) are computed RESIDUAL_CHUNK_ROWS at a time.
CHUNK_ROWS = 4096
RESIDUAL_CHUNK_ROWS = 4 * CHUNK_ROWS


def _rot_apply(R: np.ndarray, X: np.ndarray) -> np.ndarray:
    return np.einsum("mij,mj->mi", R, X)


def point_weights(w: dict[str, Any], data: Data, n_views: int, *, samples: bool = True) -> dict[str, np.ndarray]:
    """Per-observation weights {block key: (M,)} from per-block weights (a scalar or (V,)),
    times each depth sample's own weight (its confidence) unless ``samples`` is False."""
    out = {}
    for key, kind, ci in data.blocks():
        o = data.block_obs(kind, ci)
        wv = np.broadcast_to(np.asarray(w[key], float), (max(n_views, 1),))
        out[key] = wv[o.vi] if len(o.vi) else np.zeros(0)
        if samples and kind == "depth" and o.w is not None and len(o.vi):
            out[key] = out[key] * o.w
    return out


# --- residual rows of a few views at a time -----------------------------------------------
@dataclass
class Piece:
    """Weighted residual rows of a group of consecutive views, sorted by view.

    rows : (m,) int, positions of these rows in the full residual vector (block order of
    :meth:`Data.blocks`: x/y per point for reprojection, one row per depth sample);
    r : (m,) weighted residuals; vi : (m,) view index, non-decreasing; J : (m, n_shared + 6)
    weighted Jacobian, the shared columns in Layout order and then the 6 pose columns
    (w rad, t mm) of the row's own view (None without jac).
    """

    rows: np.ndarray
    r: np.ndarray
    vi: np.ndarray
    J: np.ndarray | None

    def segments(self) -> Iterator[tuple[int, int, int]]:
        """(view, start, stop) of each view's rows in this piece."""
        if not len(self.vi):
            return
        cut = np.flatnonzero(np.diff(self.vi)) + 1
        starts = np.r_[0, cut]
        stops = np.r_[cut, len(self.vi)]
        for s, e in zip(starts.tolist(), stops.tolist()):
            yield int(self.vi[s]), s, e


def _by_view(vi: np.ndarray, n_views: int) -> tuple[np.ndarray | None, np.ndarray]:
    """(order, starts (V + 1,)): observation indices sorted by view (stable; None when
    ``vi`` is sorted already, the usual case) and where each view's run starts in that order."""
    vi = np.asarray(vi)
    if len(vi) < 2 or np.all(vi[1:] >= vi[:-1]):
        order, svi = None, vi
    else:
        order = np.argsort(vi, kind="stable")
        svi = vi[order]
    return order, np.searchsorted(svi, np.arange(n_views + 1))


def view_groups(data: Data, n_views: int, chunk_rows: int) -> list[tuple[int, int]]:
    """Consecutive view ranges [a, b) holding about ``chunk_rows`` residual rows each."""
    per = np.zeros(n_views, int)
    for _, kind, ci in data.blocks():
        o = data.block_obs(kind, ci)
        per = per + (2 if kind == "reproj" else 1) * np.bincount(o.vi, minlength=n_views)[:n_views]
    groups, a, acc = [], 0, 0
    for v, k in enumerate(per.tolist()):
        acc += k
        if acc >= chunk_rows:
            groups.append((a, v + 1))
            a, acc = v + 1, 0
    if a < n_views:
        groups.append((a, n_views))
    return groups


def _put(X: np.ndarray, D: np.ndarray, cols: np.ndarray) -> None:
    """Write D (M, R, K) into the shared columns ``cols`` (K,) of X (M * R, ...); -1 = fixed."""
    free = cols >= 0
    if free.any():
        X[:, cols[free]] = D[:, :, free].reshape(len(X), -1)


def _reproj_rows(st: State, data: Data, lay: Layout, ci: int, idx: np.ndarray, wv: np.ndarray,
                 row0: int, jac: bool):
    """Reprojection rows of camera ``ci`` for its points ``idx``: (rows, r, vi, J) as in Piece."""
    o = data.reproj[ci]
    vi = o.vi[idx]
    R_c, t_c = st.R_ref_cam[ci], st.t_ref_cam_mm[ci]
    RXb = _rot_apply(st.R_ref_board[vi], o.X[idx])
    a = RXb + st.t_ref_board_mm[vi] - t_c
    uv, dP, dI = K.project(a @ R_c, st.intr[ci], jac=jac, lens_model=data.lens_models[ci])  # a @ R = R^T a
    wt = wv[vi][:, None]
    r = (wt * (uv - o.uv[idx])).ravel()
    rows = row0 + (2 * idx[:, None] + np.arange(2)).ravel()
    if not jac:
        return rows, r, np.repeat(vi, 2), None
    ng = lay.n_shared
    X = np.zeros((len(r), ng + 6))
    wt = wt[:, :, None]
    _put(X, wt * dI, lay.intr_cols[ci])
    dPr = dP @ R_c.T  # d uv / d X_ref
    dpose = np.concatenate([-np.einsum("mij,mjk->mik", dPr, K.skew(RXb)), dPr], axis=2)
    X[:, ng:] = (wt * dpose).reshape(-1, 6)
    if np.any(lay.ext_cols[ci] >= 0):
        dext = np.concatenate([np.einsum("mij,mjk->mik", dPr, K.skew(a)), -dPr], axis=2)
        _put(X, wt * dext, lay.ext_cols[ci])
    return rows, r, np.repeat(vi, 2), X


def _depth_rows(st: State, data: Data, lay: Layout, ci: int, idx: np.ndarray, wv: np.ndarray,
                row0: int, jac: bool):
    """Depth-to-board-plane rows of ToF camera ``ci`` for its samples ``idx``: (rows, r, vi, J)."""
    o = data.depth[ci]
    lens = data.lens_models[ci]
    intr = st.intr[ci]
    R_c, t_c = st.R_ref_cam[ci], st.t_ref_cam_mm[ci]
    vi = o.vi[idx]
    xy, dxy = K.unproject(o.pix[idx], intr, jac=jac, xy=o.undistorted(intr, idx, lens), lens_model=lens)
    ray = np.column_stack([xy, np.ones(len(xy))])
    n = st.R_ref_board[vi][:, :, 2]
    a = st.t_ref_board_mm[vi] - t_c
    b = ray @ R_c.T
    s = np.einsum("mi,mi->m", n, a)
    q = np.einsum("mi,mi->m", n, b)
    z = s / q
    L = np.linalg.norm(ray, axis=1) if o.depth_kind == "radial" else np.ones(len(z))
    pred, dm_dp, dm_dt = o.model.jacobian_measured_from_true(
        st.dm[ci], z * L, pix_n=None if o.pix_n is None else o.pix_n[idx])
    wd = wv[vi] if o.w is None else wv[vi] * o.w[idx]
    r = wd * (pred - o.meas[idx])
    rows = row0 + idx
    if not jac:
        return rows, r, vi, None
    ng = lay.n_shared
    X = np.zeros((len(r), ng + 6))
    g = (wd * dm_dt * L)[:, None]  # d residual / d z
    dz_wv = np.cross(n, a) / q[:, None] - (z / q)[:, None] * np.cross(n, b)
    X[:, ng:] = g * np.concatenate([dz_wv, n / q[:, None]], axis=1)
    dz_we = -(z / q)[:, None] * np.cross(b, n)
    _put(X, (g * np.concatenate([dz_we, -n / q[:, None]], axis=1))[:, None, :], lay.ext_cols[ci])
    n_cam = n @ R_c  # R_c^T n
    dtrue_dxy = (-(z / q) * L)[:, None] * n_cam[:, :2]
    if o.depth_kind == "radial":
        dtrue_dxy = dtrue_dxy + (z / L)[:, None] * xy
    dintr = (wd * dm_dt)[:, None] * np.einsum("mi,mik->mk", dtrue_dxy, dxy)
    _put(X, dintr[:, None, :], lay.intr_cols[ci])
    _put(X, (wd[:, None] * dm_dp)[:, None, :], lay.dm_cols[ci])
    return rows, r, vi, X


def pieces(st: State, data: Data, lay: Layout, w: dict[str, Any], *, jac: bool = True,
           chunk_rows: int | None = None) -> Iterator[Piece]:
    """The weighted residuals (and Jacobian) of all rows, a few whole views at a time.

    w : {block key: weight (1 / sigma)}, a scalar or one per view (V,).
    Each Piece covers the views of one :func:`view_groups` range, so its arrays are
    O(chunk_rows) whatever the number of views (default CHUNK_ROWS, or
    RESIDUAL_CHUNK_ROWS without ``jac``).
    """
    if chunk_rows is None:
        chunk_rows = CHUNK_ROWS if jac else RESIDUAL_CHUNK_ROWS
    V = len(st.R_ref_board)
    offs = data.offsets()
    blocks = []
    for (key, kind, ci), n in zip(data.blocks(), data.n_rows):
        if n:
            wv = np.broadcast_to(np.asarray(w[key], float), (max(V, 1),))
            fn = _reproj_rows if kind == "reproj" else _depth_rows
            blocks.append((fn, ci, wv, offs[key]) + _by_view(data.block_obs(kind, ci).vi, V))
    for a, b in view_groups(data, V, chunk_rows):
        parts = []
        for fn, ci, wv, row0, order, starts in blocks:
            idx = np.arange(starts[a], starts[b]) if order is None else order[starts[a]:starts[b]]
            if len(idx):
                parts.append(fn(st, data, lay, ci, idx, wv, row0, jac))
        if not parts:
            continue
        if len(parts) == 1:
            rows, r, vi, J = parts[0]
        else:
            vi = np.concatenate([p[2] for p in parts])
            o = np.argsort(vi, kind="stable")  # per view: the blocks in row order
            vi = vi[o]
            rows = np.concatenate([p[0] for p in parts])[o]
            r = np.concatenate([p[1] for p in parts])[o]
            J = np.concatenate([p[3] for p in parts])[o] if jac else None
        del parts
        yield Piece(rows, r, vi, J)
        del rows, r, vi, J  # before the next piece is computed: one piece alive at a time


def evaluate(st: State, data: Data, lay: Layout, w: dict[str, Any], *, jac: bool = True):
    """Weighted residual vector (m,) (and the whole sparse (m, n) Jacobian when ``jac``).

    The solve itself never builds the whole Jacobian (:func:`normal_equations`); it is
    here for tests and diagnostics. w : as in :func:`pieces`.
    """
    res = np.empty(sum(data.n_rows))
    rr, cc, vv = [], [], []
    ng = lay.n_shared
    for pc in pieces(st, data, lay, w, jac=jac):
        res[pc.rows] = pc.r
        if jac:
            cols = np.concatenate([np.broadcast_to(np.arange(ng), (len(pc.rows), ng)),
                                   lay.pose_cols[pc.vi]], axis=1)
            keep = pc.J != 0
            rr.append(np.broadcast_to(pc.rows[:, None], keep.shape)[keep])
            cc.append(cols[keep])
            vv.append(pc.J[keep])
    if not jac:
        return res
    if not rr:
        return res, sp.csr_matrix((len(res), lay.n))
    return res, sp.csr_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))),
                              shape=(len(res), lay.n))


# --- normal equations in block-arrow form (tofcal.solve.lm.Normal) -----------------------------
def normal_equations(st: State, data: Data, lay: Layout, w: dict[str, Any], *,
                     chunk_rows: int | None = None) -> Normal:
    """Accumulate :class:`Normal` view by view from :func:`pieces` (w, chunk_rows as there)."""
    ns, V = lay.n_shared, len(st.R_ref_board)
    A, g = np.zeros((ns, ns)), np.zeros(ns)
    W, U, gp = np.zeros((V, ns, 6)), np.zeros((V, 6, 6)), np.zeros((V, 6))
    r = np.empty(sum(data.n_rows))
    for pc in pieces(st, data, lay, w, chunk_rows=chunk_rows):
        r[pc.rows] = pc.r
        for v, s, e in pc.segments():
            X = pc.J[s:e]
            G = X.T @ X
            b = X.T @ pc.r[s:e]
            A += G[:ns, :ns]
            W[v] += G[:ns, ns:]
            U[v] += G[ns:, ns:]
            g += b[:ns]
            gp[v] += b[ns:]
        pc = X = None  # (the generator computes the next piece while the loop variable lives)
    return Normal(A, W, U, g, gp, r)


def leverages(st: State, data: Data, lay: Layout, w: dict[str, Any], cov: Covariance, *,
              chunk_rows: int | None = None) -> np.ndarray:
    """Hat diagonal ``h_i = J_i (J^T J)^-1 J_i^T`` (m,), in evaluate's row order.

    A row touches the shared parameters and its view's pose only, so h_i needs the
    (ns + 6)^2 covariance block of that view: computed view by view, never the whole J.
    cov : :func:`covariance` of the same weighted problem (w as in :func:`pieces`).
    """
    h = np.empty(sum(data.n_rows))
    for pc in pieces(st, data, lay, w, chunk_rows=chunk_rows):
        for v, s, e in pc.segments():
            X = pc.J[s:e]
            h[pc.rows[s:e]] = np.einsum("ij,ij->i", X @ cov.view_block(v), X)
        pc = X = None
    return h


def solve_lm(st: State, data: Data, lay: Layout, w: dict[str, Any], *, max_iterations: int = 100,
             ftol: float = 1e-12, xtol: float = 1e-10) -> tuple[State, LMInfo]:
    """Levenberg-Marquardt (tofcal.solve.lm.levenberg_marquardt, the one LM core) on the
    exact normal equations of this problem; memory: the blocks of :class:`Normal` plus one
    piece of Jacobian."""
    if lay.n == 0:
        r = evaluate(st, data, lay, w, jac=False)
        c = 0.5 * float(r @ r)
        return st, LMInfo(0, c, c, True, "nothing to optimize")

    def cost(s: State):
        r = evaluate(s, data, lay, w, jac=False)
        return 0.5 * float(r @ r), None

    return levenberg_marquardt(
        cost, lambda s, _: normal_equations(s, data, lay, w),
        lambda s, dg, dp: lay.apply(s, np.concatenate([dg, dp.ravel()])), st, n_params=lay.n,
        max_iterations=max_iterations, ftol=ftol, xtol=xtol)
