"""An independent IR renderer for the hole board (not tofcal.synth, not tests/test_holes.py).

A small, self-contained model of a ToF amplitude image of a drilled plate in front of a
wall, written from the physics and not from tofcal's renderers, so that the detector is
tested on images it was not tuned on:

- camera: pinhole with mild radial + tangential distortion (Brown-Conrady, own code);
  every pixel is supersampled ``ss x ss`` (area integration), each sub-ray undistorted by
  fixed-point iteration and intersected with the plate plane (ray-plane intersection);
- scene: the plate (``Board`` geometry: round through-holes, plate outline) and behind it a
  wall plane at ``wall_mm`` (along the camera's z, tilted a little), both Lambertian;
- IR amplitude: active illumination at the camera, so the return falls with the squared
  radial distance and with the cosine of the incidence angle, times an albedo, times
  the lens vignetting ``cos^4`` of the field angle times a mild extra falloff;
- sensor: optional Gaussian optical blur, shot noise (Poisson in electrons), Gaussian read
  noise, a dark 16-bit output (plate at ~1 m about ``plate_dn`` DN of 65535) and a few
  hot pixels.

Conditions (:data:`CONDITIONS`) draw seeded poses: frontal, tilted 30 / 45 degrees about
both axes, partly out of view (a quarter to a half of the plate outside the image, holes
cut by the image edge), and noisy. Truth: the projections of the true hole centres
(through the distortion) and, for each hole, whether its whole image lies inside the frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tofcal.board import Board

BOARD_SPEC = "holes:8x8:70:40:800x600"
SIZE = (320, 240)


@dataclass(frozen=True)
class Lens:
    """Pinhole + Brown-Conrady distortion (k1, k2, p1, p2), OpenCV pixel centres."""

    fx: float = 252.0
    fy: float = 251.0
    cx: float = 161.3
    cy: float = 118.6
    k1: float = -0.09
    k2: float = 0.02
    p1: float = 4e-4
    p2: float = -3e-4

    def distort(self, x: np.ndarray, y: np.ndarray):
        r2 = x * x + y * y
        rad = 1 + self.k1 * r2 + self.k2 * r2 * r2
        xd = x * rad + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
        yd = y * rad + self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
        return xd, yd

    def project(self, X: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points -> (N, 2) px."""
        x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
        xd, yd = self.distort(x, y)
        return np.column_stack([self.fx * xd + self.cx, self.fy * yd + self.cy])

    def rays(self, u: np.ndarray, v: np.ndarray, iterations: int = 12):
        """Undistorted normalized (x, y) of pixel positions (fixed-point inversion)."""
        xd, yd = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        x, y = xd.copy(), yd.copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            rad = 1 + self.k1 * r2 + self.k2 * r2 * r2
            dx = 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
            dy = self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
            x, y = (xd - dx) / rad, (yd - dy) / rad
        return x, y


@dataclass(frozen=True)
class Scene:
    """Photometry and sensor of one rendering."""

    plate_albedo: float = 0.8
    wall_albedo: float = 0.5
    wall_mm: float = 2400.0          # wall distance along z (the wall is tilted a little)
    plate_dn: float = 2200.0         # DN of a frontal plate at 1 m, image centre
    e_per_dn: float = 0.5            # electrons per DN: shot noise sigma = sqrt(DN / 0.5)
    read_noise_dn: float = 6.0
    dark_dn: float = 40.0            # black level
    blur_px: float = 0.0
    hot_pixels: int = 6
    ss: int = 5                      # supersampling per axis
    spot_deg: float = 0.0            # illuminator cone: exp(-(field angle / spot)^2); 0 = flat
    thickness_mm: float = 0.0        # plate thickness: the holes' inner walls show under tilt
    wall_texture: float = 0.0        # relative albedo modulation of the wall
    light_mm: tuple = (0.0, 0.0, 0.0)  # illuminator position in the camera frame: off the
    #                                    lens centre the plate casts a shadow on the wall that
    #                                    the holes show (the light through a hole lands beside it)
    ambient: float = 0.05            # share of the light a shadowed wall still returns


def rotation(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    """R = Rz Rx Ry (degrees)."""
    ax, ay, az = np.radians([rx_deg, ry_deg, rz_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    Ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    Rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


@dataclass
class View:
    ir: np.ndarray                 # (h, w) uint16
    truth_px: np.ndarray           # (64, 2) projected true hole centres
    inside: np.ndarray             # (64,) bool: the hole and a ring around it lie in the frame
    R: np.ndarray
    t: np.ndarray
    meta: dict = field(default_factory=dict)


def _hole_mask(board: Board, bx, by):
    p = board.pitch_mm
    c = np.clip(np.round(bx / p), 0, board.cols - 1)
    r = np.clip(np.round(by / p), 0, board.rows - 1)
    return (bx - c * p) ** 2 + (by - r * p) ** 2 <= (board.hole_diameter_mm / 2) ** 2


def render(board: Board, lens: Lens, R: np.ndarray, t: np.ndarray, scene: Scene,
           rng: np.random.Generator, size=SIZE) -> np.ndarray:
    """(h, w) uint16 IR amplitude of the plate at pose (R, t): X_cam = R X_board + t."""
    import cv2

    w, h = size
    n = R[:, 2]                                   # plate normal (board +z) in the camera
    d_plate = float(n @ t)
    # wall: plane through (0, 0, wall_mm), slightly tilted so it is not fronto-parallel
    nw = np.array([0.05, -0.03, 1.0])
    nw /= np.linalg.norm(nw)
    d_wall = nw[2] * scene.wall_mm
    cx_b, cy_b = (board.cols - 1) * board.pitch_mm / 2, (board.rows - 1) * board.pitch_mm / 2
    pw, ph = board.plate_mm
    acc = np.zeros((h, w))
    ss = scene.ss
    for a in range(ss):
        for b in range(ss):
            u, v = np.meshgrid(np.arange(w) + (a + 0.5) / ss - 0.5, np.arange(h) + (b + 0.5) / ss - 0.5)
            x, y = lens.rays(u, v)
            ray = np.stack([x, y, np.ones_like(x)], -1)
            norm = np.linalg.norm(ray, axis=-1)
            s = d_plate / (ray @ n)                          # z of the plate hit
            P = ray * s[..., None] - t
            bx, by = P @ R[:, 0], P @ R[:, 1]                # board coordinates, mm
            on = (s > 0) & (np.abs(bx - cx_b) <= pw / 2) & (np.abs(by - cy_b) <= ph / 2)
            hole = _hole_mask(board, bx, by)
            plate = on & ~hole
            inner = np.zeros_like(plate)
            if scene.thickness_mm > 0:      # through the front face: does it leave the back face?
                s2 = (d_plate + scene.thickness_mm) / (ray @ n)
                P2 = ray * s2[..., None] - t
                bx2, by2 = P2 @ R[:, 0], P2 @ R[:, 1]
                p_ = board.pitch_mm
                ci = np.clip(np.round(bx / p_), 0, board.cols - 1) * p_
                ri = np.clip(np.round(by / p_), 0, board.rows - 1) * p_
                inner = on & hole & ((bx2 - ci) ** 2 + (by2 - ri) ** 2 > (board.hole_diameter_mm / 2) ** 2)
            cos_p = np.abs(ray @ n) / norm
            amp_p = scene.plate_albedo * cos_p / (s * norm / 1000.0) ** 2
            sw = d_wall / (ray @ nw)
            cos_w = np.abs(ray @ nw) / norm
            amp_w = scene.wall_albedo * cos_w / (sw * norm / 1000.0) ** 2
            if any(scene.light_mm):          # wall shadow: does the light reach the wall point?
                L = np.asarray(scene.light_mm, float)
                Wp = ray * sw[..., None]
                dvec = Wp - L
                tt = (d_plate - L @ n) / (dvec @ n)
                Q = L + dvec * tt[..., None] - t
                qx, qy = Q @ R[:, 0], Q @ R[:, 1]
                blocked = (tt > 0) & (tt < 1) & (np.abs(qx - cx_b) <= pw / 2) & (np.abs(qy - cy_b) <= ph / 2) \
                    & ~_hole_mask(board, qx, qy)
                amp_w = np.where(blocked, scene.ambient * amp_w, amp_w)
            if scene.wall_texture > 0:
                wx, wy = x * sw, y * sw
                amp_w = amp_w * (1 + scene.wall_texture * np.sin(wx / 37.0 + 1.3) * np.sin(wy / 23.0))
            # inner hole wall: plate material seen at grazing incidence (sin of the ray-normal angle)
            amp_i = scene.plate_albedo * 0.6 * np.sqrt(np.clip(1 - cos_p ** 2, 0, 1)) / (s * norm / 1000.0) ** 2
            cos_field = 1.0 / norm
            vig = cos_field ** 4 * (1.0 - 0.08 * (x * x + y * y))
            if scene.spot_deg > 0:
                vig = vig * np.exp(-(np.degrees(np.arccos(cos_field)) / scene.spot_deg) ** 2)
            acc += np.where(plate, amp_p, np.where(inner, amp_i, amp_w)) * vig
    img = acc / ss ** 2 * scene.plate_dn / scene.plate_albedo
    if scene.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), scene.blur_px)
    e = rng.poisson(np.maximum(img, 0) * scene.e_per_dn) / scene.e_per_dn
    dn = e + scene.dark_dn + rng.normal(0, scene.read_noise_dn, img.shape)
    for _ in range(scene.hot_pixels):
        dn[rng.integers(h), rng.integers(w)] = rng.uniform(8000, 30000)
    return np.clip(np.round(dn), 0, 65535).astype(np.uint16)


def truth(board: Board, lens: Lens, R: np.ndarray, t: np.ndarray, size=SIZE, margin_mm: float = 35.0,
          pad_px: float = 0.5):
    """(N, 2) projected hole centres; (N,) True where the hole grown by ``margin_mm`` projects
    wholly inside the image, ``pad_px`` from its edges (a hole a detector can be expected to
    measure)."""
    obj = board.object_points()
    X = obj @ R.T + t
    px = lens.project(X)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    rr = board.hole_diameter_mm / 2 + margin_mm
    w, h = size
    inside = np.zeros(len(obj), bool)
    for k, o in enumerate(obj):
        ring = np.column_stack([o[0] + rr * np.cos(ang), o[1] + rr * np.sin(ang), np.zeros(24)])
        q = lens.project(ring @ R.T + t)
        inside[k] = bool(np.all((q[:, 0] > pad_px) & (q[:, 0] < w - 1 - pad_px)
                                & (q[:, 1] > pad_px) & (q[:, 1] < h - 1 - pad_px)))
    return px, inside


# conditions: tilt magnitude range (deg, about both axes), hole size range (px across),
# share of the grid pushed out of the frame, and the scene; each view also draws its own
# wall distance behind the plate and albedos (:func:`scene_for_view`)
CONDITIONS = {
    "frontal": dict(tilt=(0.0, 8.0), hole_px=(8.0, 14.0), out=(0.0, 0.0), scene=Scene()),
    "tilt30": dict(tilt=(25.0, 30.0), hole_px=(8.5, 14.0), out=(0.0, 0.0), scene=Scene(blur_px=0.4)),
    "tilt45": dict(tilt=(40.0, 45.0), hole_px=(9.0, 14.0), out=(0.0, 0.0), scene=Scene(blur_px=0.4)),
    "partial": dict(tilt=(0.0, 30.0), hole_px=(9.0, 14.0), out=(0.25, 0.5), scene=Scene(blur_px=0.4)),
    # very dark: a plate of ~300 DN, shot noise sigma ~25 DN plus read noise 15 DN
    "noisy": dict(tilt=(0.0, 35.0), hole_px=(8.0, 12.0), out=(0.0, 0.0),
                  scene=Scene(plate_dn=300.0, read_noise_dn=15.0, blur_px=0.8)),
    # a bright wall close behind a dark plate: the holes are brighter than the plate
    "bright": dict(tilt=(0.0, 35.0), hole_px=(8.0, 14.0), out=(0.0, 0.0),
                   scene=Scene(plate_albedo=0.25, wall_albedo=0.9, blur_px=0.4), bright=True),
}


def scene_for_view(cond: dict, z_mm: float, rng: np.random.Generator) -> Scene:
    """The condition's scene with this view's wall distance and albedos."""
    import dataclasses

    base = cond["scene"]
    if cond.get("bright"):
        return dataclasses.replace(base, wall_mm=z_mm + rng.uniform(150, 350),
                                   wall_albedo=rng.uniform(0.8, 0.95), plate_albedo=rng.uniform(0.15, 0.3))
    return dataclasses.replace(base, wall_mm=z_mm + rng.uniform(400, 1600), wall_albedo=rng.uniform(0.3, 0.7),
                               plate_albedo=rng.uniform(0.6, 0.9))


def draw_pose(board: Board, lens: Lens, cond: dict, rng: np.random.Generator, size=SIZE):
    """A seeded pose for a condition: tilt about both axes, roll, distance from the hole size,
    placed whole in the frame or (partial) with a share of the plate outside."""
    w, h = size
    for _ in range(200):
        mag = rng.uniform(*cond["tilt"])
        phi = rng.uniform(0, 2 * np.pi)
        rx, ry = mag * np.cos(phi), mag * np.sin(phi)       # about both axes
        rz = rng.uniform(-20, 20)
        R = rotation(rx, ry, rz)
        z = lens.fx * board.hole_diameter_mm / rng.uniform(*cond["hole_px"])
        cb = np.array([(board.cols - 1) * board.pitch_mm / 2, (board.rows - 1) * board.pitch_mm / 2, 0.0])
        out_lo, out_hi = cond["out"]
        if out_hi == 0:
            off = rng.uniform(-0.25, 0.25, 2) * np.array([w, h]) * z / lens.fx * 0.3
        else:
            # push the plate centre toward one image side so out_lo..out_hi of the grid leaves
            frac = rng.uniform(out_lo, out_hi)
            side = rng.integers(4)
            ext = (board.cols - 1) * board.pitch_mm
            shift = (0.5 - frac) * ext + board.pitch_mm * 0.5
            half = np.array([w / 2, h / 2]) * z / lens.fx
            off = np.zeros(2)
            axis, sign = side % 2, (1 if side < 2 else -1)
            off[axis] = sign * (half[axis] - shift)
            off[1 - axis] = rng.uniform(-0.15, 0.15) * half[1 - axis]
        t = np.array([off[0], off[1], z]) - R @ cb
        px, inside = truth(board, lens, R, t, size)
        n_in = int(inside.sum())
        if out_hi == 0 and n_in == board.n_points:
            return R, t
        if out_hi > 0 and 0.3 * board.n_points <= n_in <= 0.8 * board.n_points:
            return R, t
    raise RuntimeError("no pose found for the condition")


def make_views(condition: str, n: int, seed: int = 0, board: Board | None = None, lens: Lens | None = None):
    board = board or Board.parse(BOARD_SPEC)
    lens = lens or Lens()
    cond = CONDITIONS[condition]
    rng = np.random.default_rng([seed, list(CONDITIONS).index(condition)])
    views = []
    for i in range(n):
        R, t = draw_pose(board, lens, cond, rng)
        scene = scene_for_view(cond, float((R @ board.object_points().mean(axis=0) + t)[2]), rng)
        ir = render(board, lens, R, t, scene, rng)
        px, inside = truth(board, lens, R, t)
        views.append(View(ir, px, inside, R, t, {"condition": condition, "i": i}))
    return views


# ----------------------------------------------------------------------------------------
# OpenCV's detector, given a fair chance
# ----------------------------------------------------------------------------------------
UPSAMPLE = 3


def _blob_detector(hole_area_px: tuple[float, float]):
    import cv2

    p = cv2.SimpleBlobDetector_Params()
    p.minThreshold, p.maxThreshold, p.thresholdStep = 10, 240, 10
    p.minRepeatability = 2
    p.filterByArea = True
    p.minArea, p.maxArea = hole_area_px
    p.filterByCircularity = True
    p.minCircularity = 0.5            # a 45-degree ellipse has ~0.9; keep room for noise
    p.filterByInertia = True
    p.minInertiaRatio = 0.3           # cos(45 deg)^2 = 0.5 along the tilt
    p.filterByConvexity = True
    p.minConvexity = 0.8
    p.filterByColor = True
    p.blobColor = 0
    p.minDistBetweenBlobs = 4.0
    return cv2.SimpleBlobDetector_create(p)


def opencv_grid(ir: np.ndarray, board: Board, *, upsample: int = UPSAMPLE):
    """cv2.findCirclesGrid on the min-max stretched, upsampled IR: (N, 2) px in the original
    image, or None. Tries dark and bright holes, symmetric grid with and without clustering."""
    import cv2

    a = ir.astype(np.float64)
    lo, hi = np.percentile(a, [0.5, 99.5])
    g = np.clip((a - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    g = cv2.medianBlur(g, 3)                          # hot pixels
    big = cv2.resize(g, None, fx=upsample, fy=upsample, interpolation=cv2.INTER_CUBIC)
    # holes 6-16 px across at 1x: areas at the upsampled scale, with room for tilt
    det = _blob_detector(((3.0 * upsample) ** 2, (20.0 * upsample) ** 2))
    for img in (big, 255 - big):
        for flags in (cv2.CALIB_CB_SYMMETRIC_GRID, cv2.CALIB_CB_SYMMETRIC_GRID | cv2.CALIB_CB_CLUSTERING):
            ok, c = cv2.findCirclesGrid(img, (board.cols, board.rows), flags=flags, blobDetector=det)
            if ok:
                return (c.reshape(-1, 2) + 0.5) / upsample - 0.5
    return None


def opencv_correct(points: np.ndarray | None, truth_px: np.ndarray, tol_px: float = 1.0) -> bool:
    """True when every returned centre is within tol of a distinct true centre (any order)."""
    if points is None or len(points) != len(truth_px):
        return False
    d = np.linalg.norm(points[:, None] - truth_px[None], axis=2)
    j = d.argmin(axis=1)
    return bool(len(set(j.tolist())) == len(truth_px) and d[np.arange(len(j)), j].max() < tol_px)


def compare(n: int = 16, seed: int = 0, conditions=None) -> list[dict]:
    """Per condition: views found by tofcal (ids all right) and by OpenCV, tofcal's median
    centre error (corrected / uncorrected), mean holes per found view, and the errors."""
    from tofcal.detect.holes import detect_holes_ir

    board = Board.parse(BOARD_SPEC)
    rows = []
    for cond in conditions or CONDITIONS:
        views = make_views(cond, n, seed=seed)
        n_t = n_cv = n_wrong = 0
        err, err_u, pts, msgs = [], [], [], []
        for v in views:
            det = detect_holes_ir(v.ir, board)
            n_cv += opencv_correct(opencv_grid(v.ir, board), v.truth_px)
            if not det.found:
                msgs.append(det.error)
                continue
            d = np.linalg.norm(det.points_px[:, None] - v.truth_px[None], axis=2)
            if not np.array_equal(d.argmin(axis=1), det.ids):
                n_wrong += 1
                continue
            n_t += 1
            e = d[np.arange(det.n_points), det.ids]
            eu = np.linalg.norm(np.array(det.quality["points_px_uncorrected"]) - v.truth_px[det.ids], axis=1)
            err.append(np.median(e))
            err_u.append(np.median(eu))
            pts.append(det.n_points)
        rows.append({"condition": cond, "n": n, "tofcal": n_t, "opencv": n_cv, "mislabelled": n_wrong,
                     "median_px": float(np.median(err)) if err else None,
                     "median_uncorrected_px": float(np.median(err_u)) if err_u else None,
                     "holes_per_view": float(np.mean(pts)) if pts else 0.0, "errors": msgs})
    return rows


if __name__ == "__main__":
    import sys

    for r in compare(int(sys.argv[1]) if len(sys.argv) > 1 else 16):
        med = "-" if r["median_px"] is None else f"{r['median_px']:.4f} ({r['median_uncorrected_px']:.4f})"
        print(f"{r['condition']:8s} tofcal {r['tofcal']:2d}/{r['n']} (mislabelled {r['mislabelled']}) "
              f"OpenCV {r['opencv']:2d}/{r['n']}  median px corrected (uncorrected) {med}  "
              f"holes/view {r['holes_per_view']:.1f}", flush=True)
        for m in r["errors"]:
            print("    ", m)
