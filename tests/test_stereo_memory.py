"""The joint stereo solve works on its Jacobian a few views at a time (issue 7, memory).

Exact-projection problems built here (no images, no noise): the block-arrow normal
equations, the Schur covariance and the per-view leverages equal what the whole sparse
Jacobian gives, and the memory the solve needs grows with the number of views by about
the observations themselves, not by a Jacobian's worth.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stereo_sim import rig_weights, two_camera_problem
from tofcal.board import Board
from tofcal import projection as K
from tofcal.solve import _rig_problem as P
from tofcal.depth_model import get_model
from tofcal.solve.rig import _residual_sigmas
from tofcal.solve.rig import leverages_dense as _leverages

RGB = np.r_[1100.0, 1102.0, 641.3, 478.6, -0.12, 0.08, 4e-4, -3e-4, -0.02]
TOF = np.r_[262.0, 262.5, 160.7, 121.2, -0.18, 0.06, 6e-4, 4e-4, -0.01]
W = rig_weights({"rgb": 5.0, "tof": 3.0, "depth": 0.3})  # 1 / sigma: 0.2 px, 0.33 px, 3.3 mm
NAMES = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]


def _problem(n_views: int, n_depth: int, *, seed: int = 0):
    """(true state, start state, data, layout): exact RGB / IR corners of a 9x6 board and
    ``n_depth`` exact depth samples per view (z-depth, scale_offset model)."""
    rng = np.random.default_rng(seed)
    board = Board.parse("checkerboard:9x6:40")
    obj = board.object_points()
    model = get_model("scale_offset")
    R_e = Rotation.from_rotvec(np.radians([0.4, -0.7, 0.3])).as_matrix()
    t_e = np.array([-52.0, 1.8, -2.5])
    R_v = Rotation.from_rotvec(np.c_[rng.uniform(-0.5, 0.5, (n_views, 2)), rng.uniform(-0.2, 0.2, n_views)]
                               ).as_matrix()
    centre = np.array([*board.centre_mm, 0.0])
    z = rng.uniform(650.0, 1100.0, n_views)
    t_v = np.c_[rng.uniform(-0.1, 0.1, (n_views, 2)) * z[:, None], z] - R_v @ centre
    dm = np.r_[1.008, 12.0]
    vi = np.repeat(np.arange(n_views), len(obj))
    X = np.tile(obj, (n_views, 1))
    P_rgb = np.einsum("mij,mj->mi", R_v[vi], X) + t_v[vi]
    uv_rgb = K.project(P_rgb, RGB, jac=False)[0]
    uv_tof = K.project((P_rgb - t_e) @ R_e, TOF, jac=False)[0]
    d_vi = np.repeat(np.arange(n_views), n_depth)
    d_pix = np.c_[rng.uniform(60, 260, len(d_vi)), rng.uniform(50, 190, len(d_vi))]
    xy = K.unproject(d_pix, TOF, jac=False)[0]
    b = np.c_[xy, np.ones(len(xy))] @ R_e.T
    n = R_v[d_vi][:, :, 2]
    z_true = np.einsum("mi,mi->m", n, t_v[d_vi] - t_e) / np.einsum("mi,mi->m", n, b)
    d_meas = model.measured_from_true(dm, z_true)
    st, data, lay = two_camera_problem(RGB.copy(), TOF.copy(), R_e, t_e, dm, R_v, t_v, (X, uv_rgb, vi),
                                       (X, uv_tof, vi), (d_pix, d_meas, d_vi), "z", model, names=NAMES)
    scale = np.ones(lay.n)
    scale[:lay.n_shared] = np.abs(np.r_[RGB, TOF, np.ones(6), 1.0, 10.0]) * 1e-3
    scale[lay.pose_cols[:, :3].ravel()] = 2e-3  # rad
    scale[lay.pose_cols[:, 3:].ravel()] = 2.0  # mm
    start = lay.apply(st, scale * rng.uniform(-1, 1, lay.n))
    return st, start, data, lay


@pytest.fixture(scope="module")
def small():
    st, start, data, lay = _problem(4, 60, seed=1)
    r, J = P.evaluate(start, data, lay, W)
    return start, data, lay, r, J.toarray()


def test_block_normal_equations_are_those_of_the_whole_jacobian(small):
    st, data, lay, r, J = small
    A = J.T @ J
    for chunk_rows in (None, 1, 10 ** 6):  # default, one view per piece, all views at once
        ne = P.normal_equations(st, data, lay, W, chunk_rows=chunk_rows)
        np.testing.assert_allclose(ne.full_matrix(), A, rtol=0, atol=1e-12 * np.abs(A).max())
        np.testing.assert_allclose(np.r_[ne.g, ne.gp.ravel()], J.T @ r, rtol=0,
                                   atol=1e-12 * np.abs(J.T @ r).max())
        np.testing.assert_array_equal(ne.r, r)


def test_schur_covariance_and_leverages_match_the_dense_inverse(small):
    st, data, lay, _, J = small
    A = J.T @ J
    Ainv = np.linalg.inv(A)
    ne = P.normal_equations(st, data, lay, W)
    cov = P.covariance(ne)
    s = np.sqrt(np.diag(Ainv))
    np.testing.assert_allclose(cov.full() / np.outer(s, s), Ainv / np.outer(s, s), rtol=0, atol=1e-8)
    ns = lay.n_shared
    np.testing.assert_allclose(np.diag(cov.shared), np.diag(Ainv)[:ns], rtol=1e-8, atol=0)
    k = np.r_[np.arange(ns), lay.pose_cols[2]]
    np.testing.assert_allclose(cov.view_block(2) / np.outer(s[k], s[k]), Ainv[np.ix_(k, k)] / np.outer(s[k], s[k]),
                               rtol=0, atol=1e-8)
    h = P.leverages(st, data, lay, W, cov, chunk_rows=1)
    import scipy.sparse as sp

    np.testing.assert_allclose(h, _leverages(sp.csr_matrix(J), Ainv), rtol=1e-7, atol=1e-10)
    assert h.sum() == pytest.approx(lay.n, rel=1e-8)  # trace of the hat matrix


def test_schur_lm_recovers_exact_data():
    truth, start, data, lay = _problem(5, 200, seed=2)
    st, info = P.solve_lm(start, data, lay, W)
    assert info.converged and info.cost < 1e-12 * info.initial_cost
    for a, b in zip(st.intr, truth.intr):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(st.t_ref_cam_mm, truth.t_ref_cam_mm, atol=1e-6)
    np.testing.assert_allclose(st.dm[1], truth.dm[1], rtol=1e-8)
    np.testing.assert_allclose(st.t_ref_board_mm, truth.t_ref_board_mm, atol=1e-6)


def _solve_peak_bytes(n_views: int, n_depth: int) -> tuple[int, int]:
    """tracemalloc peak of a solve's Jacobian work (LM iterations, the leverage-corrected
    sigmas, the covariance) above what was allocated before; and the data's bytes."""
    _, start, data, lay = _problem(n_views, n_depth, seed=3)
    data_bytes = sum(a.nbytes for o in data.reproj for a in (o.X, o.uv, o.vi))
    data_bytes += sum(a.nbytes for a in (data.depth[1].pix, data.depth[1].meas, data.depth[1].vi))
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        st, _ = P.solve_lm(start, data, lay, W, max_iterations=2)
        _residual_sigmas(st, data, lay, W)
        P.covariance(P.normal_equations(st, data, lay, W)).full()
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    return peak, data_bytes


def test_solve_memory_grows_by_the_observations_not_by_the_jacobian(monkeypatch):
    """One view per piece of Jacobian, so the peak is one view's Jacobian plus what grows
    with the views. 3000 depth rows per view: the observations are ~100 KB per view, the
    Jacobian's values alone 23 x 8 B per depth row (~0.55 MB per view, ~1.6 MB as COO)."""
    monkeypatch.setattr(P, "CHUNK_ROWS", 1)
    monkeypatch.setattr(P, "RESIDUAL_CHUNK_ROWS", 1)
    n_depth = 3000
    peak_lo, data_lo = _solve_peak_bytes(3, n_depth)
    peak_hi, data_hi = _solve_peak_bytes(12, n_depth)
    per_view_data = (data_hi - data_lo) / 9
    per_view_peak = (peak_hi - peak_lo) / 9
    jac_values_per_view = n_depth * 23 * 8
    assert per_view_peak < 2.5 * per_view_data < 0.5 * jac_values_per_view, (per_view_peak, per_view_data)
