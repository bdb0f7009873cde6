"""tofcal fuse: dense depth for a colour camera, measured against the scenes' ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from tofcal.capture import read_depth, read_image
from tofcal.depth import fuse as F
from tofcal.depth.register import Registration, register_depth
from tofcal.errors import InputError
from tofcal.formats.results import read_results
from tofcal.synth import SynthConfig
from tofcal.synth_rigs import RigSynthConfig

# the robot at half size: 640x480 colour, 88x72 ToF, two scene views (as tests/test_register.py)
CFG = RigSynthConfig("robot", scale=0.5, synth=SynthConfig(n_views=2, seed=0))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from tofcal.synth_scene import synthesize_scene

    out = tmp_path_factory.mktemp("scene")
    synthesize_scene(CFG, out)
    calib = read_results(out / "truth.json")
    reg = Registration.from_calib(calib)
    pair = F.StereoPair.from_calib(calib)
    frames = {}
    for stem in ("0000", "0001"):
        r = register_depth(reg, read_depth(out / f"depth/{stem}.png"))
        frames[stem] = (r, read_image(out / f"left/{stem}.png"), read_image(out / f"right/{stem}.png"),
                        np.load(out / f"truth/left/{stem}.npy").astype(float))
    return out, calib, reg, pair, frames


@pytest.fixture(scope="module")
def fused(scene):
    out, calib, reg, pair, frames = scene
    res = {}
    for stem, (r, L, R, t) in frames.items():
        for method in F.METHODS:
            res[stem, method] = F.fuse_depth(r.depth_mm, L, R, pair, options=F.FuseOptions(method=method))
    return res


def test_stereo_pair_and_depth_against_truth(scene):
    """The pair's pose from the extrinsics (right 60 mm to the right of left), and the stereo
    depth where the LR check keeps it: away from depth edges its median disparity error is
    below the 0.5 px SGBM's sub-pixel matching reaches (so the rectification and the
    triangulation back into LEFT are right: a wrong R1 or baseline would be pixels off)."""
    out, calib, reg, pair, frames = scene
    assert pair.left == "left" and pair.right == "right"
    assert abs(pair.t_right_left_mm[0] + 60.2) < 1.0
    r, L, R, t = frames["0000"]
    st = F.stereo_depth(L, R, pair)
    ok = np.isfinite(st.depth_mm) & ~F.true_depth_edges(t, radius_px=6)
    assert ok.mean() > 0.4  # measured 0.72 of all pixels valid; untextured surfaces fail
    f_b = pair.left_model.fx * np.linalg.norm(pair.t_right_left_mm)
    disp_err = np.abs(f_b / st.depth_mm[ok] - f_b / t[ok])
    assert np.median(disp_err) < 0.5, np.median(disp_err)
    assert np.all(st.lr_px[np.isfinite(st.depth_mm)] <= 1.0)


def test_interpolate_inside_surfaces_never_across_edges():
    """A ramp with holes is filled exactly (linear along rows and columns); a hole between two
    surfaces (a 10 % depth jump) stays a hole; a gap wider than max_gap_px stays a hole."""
    d = np.tile(1000.0 + 2.0 * np.arange(60), (40, 1))
    truth = d.copy()
    d[10:20, 10:18] = np.nan  # inside the ramp
    d[:, 30:34] = np.nan  # a band between the ramp and a nearer surface
    d[:, 34:] -= 200.0
    d[30:40, 40:] = np.nan  # reaches the border: nothing to interpolate to
    out = F.interpolate_inside(d, edge_threshold=0.03, max_gap_px=24)
    assert np.allclose(out[10:20, 10:18], truth[10:20, 10:18])
    assert np.isnan(out[:, 30:34]).all()
    assert np.isnan(F.interpolate_inside(d, max_gap_px=4)[12:18, 10:18]).all()


def test_geodesic_fill_takes_the_surface_on_its_own_side_of_a_colour_edge():
    """Two colour regions meeting at column 30 and depth known only far from the border (a
    wide band of holes straddling it, nearer to the other side's samples): each hole takes
    its own colour region's depth, not the nearer sample's."""
    img = np.zeros((40, 60, 3), np.uint8)
    img[:, :30] = (40, 160, 40)
    img[:, 30:] = (200, 60, 60)
    d = np.where(np.arange(60) < 30, 1000.0, 2000.0) * np.ones((40, 1))
    d[:, 5:36] = np.nan  # columns 21-29 are region 1's but nearer to region 2's samples (column 36)
    filled, cost, seed = F.geodesic_fill(d, img, color_weight=8.0)
    assert np.all(filled[:, :30] == 1000.0) and np.all(filled[:, 30:] == 2000.0)
    assert (seed >= 0).all() and np.all(cost[np.isfinite(d)] == 0)
    # with no colour weight it is the Euclidean nearest sample: the wrong surface there
    plain, _, _ = F.geodesic_fill(d, img, color_weight=0.0)
    assert np.all(plain[:, 21:30] == 2000.0) and np.all(plain[:, :20] == 1000.0)


def _rows(fused, frames):
    rows = {}
    for (stem, method), fd in fused.items():
        t = frames[stem][3]
        for name, d in fd.stages.items():
            rows[stem, method, name] = F.score_depth(d, t)
    return rows


def test_recipe_and_guided_against_truth(scene, fused):
    """The issue's measurements on both views: each stage of the recipe adds coverage; the
    registered ToF depth is within the ToF noise (MAE below 2x the median injected sigma,
    6.9 mm, the edges excluded: < 1 % more than 1 % off); the guided default reaches full
    coverage and beats the recipe on the overall MAE and >1 % share and on both within 3 px
    of the true depth edges (measured: guided 9.7-10.4 mm / 3.3-3.4 %, edges 130-136 mm /
    40-44 %; recipe 14.7-16.7 mm / 12-13 %, edges 187-204 mm / 74-75 %)."""
    out, calib, reg, pair, frames = scene
    rows = _rows(fused, frames)
    for stem in frames:
        cov = [rows[stem, "recipe", s]["coverage"] for s in F.RECIPE_STAGES]
        assert all(b >= a for a, b in zip(cov, cov[1:])) and cov[-1] == 1.0
        reg_row = rows[stem, "recipe", "registered"]
        assert reg_row["bad"] < 0.01 and reg_row["mae_mm"] < 2 * 6.9
        g, rc = rows[stem, "guided", "guided"], rows[stem, "recipe", "median"]
        assert g["coverage"] >= 0.99
        assert g["mae_mm"] < rc["mae_mm"] and g["bad"] < rc["bad"]
        assert g["edge_mae_mm"] < rc["edge_mae_mm"] and g["edge_bad"] < rc["edge_bad"]
        # margins, not a coin toss: at least a fifth better overall and at the edges
        assert g["mae_mm"] < 0.8 * rc["mae_mm"] and g["edge_bad"] < 0.8 * rc["edge_bad"]
        assert g["bad"] < 0.05


def test_confidence_and_source(scene, fused):
    """Every value has a source and a non-zero confidence; ToF samples are 255 and trusted
    above every fill; the confidence ranks the error: the pixels above the median confidence
    have a smaller mean error than those below."""
    out, calib, reg, pair, frames = scene
    for (stem, method), fd in fused.items():
        t = frames[stem][3]
        ok = np.isfinite(fd.depth_mm)
        assert np.all((fd.source != F.NONE) == ok) and np.all((fd.confidence > 0) == ok)
        tof = fd.source == F.TOF
        assert np.all(fd.confidence[tof] == 255) and fd.confidence[ok & ~tof].max() < 255
        if method == "recipe":  # the median moves values, so compare before it
            continue
        e = np.abs(fd.depth_mm - t)
        hi = ok & (fd.confidence >= 200)
        lo = ok & (fd.confidence < 200)
        assert e[hi].mean() < e[lo].mean()
        prop = fd.source == F.PROPAGATED_TOF
        near = prop & (fd.confidence >= 150)
        far = prop & (fd.confidence < 150)
        assert e[near].mean() < e[far].mean()


def test_stages_are_selectable(scene):
    out, calib, reg, pair, frames = scene
    r, L, R, t = frames["0000"]
    fd = F.fuse_depth(r.depth_mm, L, options=F.FuseOptions(method="recipe", stages=("interpolated", "segment")))
    assert list(fd.stages) == ["registered", "interpolated", "segment"]
    assert fd.coverage == 1.0 and not (fd.source == F.STEREO).any()
    g = F.fuse_depth(r.depth_mm, L, options=F.FuseOptions(stages=()))
    assert list(g.stages) == ["registered", "guided"] and g.coverage == 1.0


def test_bad_inputs_name_the_problem(scene):
    out, calib, reg, pair, frames = scene
    r, L, R, t = frames["0000"]
    with pytest.raises(InputError, match="left image is 10x8 px; the registered depth is 640x480"):
        F.fuse_depth(r.depth_mm, np.zeros((8, 10, 3), np.uint8), R, pair)
    with pytest.raises(InputError, match="stereo stage needs the right image"):
        F.fuse_depth(r.depth_mm, L)
    with pytest.raises(InputError, match="no camera 'nosuch'"):
        F.StereoPair.from_calib(calib, right="nosuch")
    with pytest.raises(InputError, match="'tof' is not a colour camera"):
        F.StereoPair.from_calib(calib, right="tof")
    with pytest.raises(InputError, match="method must be one of"):
        F.FuseOptions(method="magic")
    with pytest.raises(InputError, match="unknown stage 'registered'"):
        F.FuseOptions(stages=("registered",))


def test_cli_fuse(scene, run_cli, tmp_path):
    import cv2

    out, calib, reg, pair, frames = scene
    code, so, se = run_cli("fuse", out / "truth.json", out, "-o", tmp_path / "f", "--stages")
    assert code == 0, se
    assert "2 views fused into left (guided)" in so and "against the truth" in so
    png = cv2.imread(str(tmp_path / "f/0000.png"), cv2.IMREAD_UNCHANGED)
    conf = cv2.imread(str(tmp_path / "f/0000.confidence.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (480, 640) and (png > 0).mean() >= 0.99
    assert conf.dtype == np.uint8 and conf.shape == (480, 640)
    r, L, R, t = frames["0000"]
    direct = F.fuse_depth(r.depth_mm, L, R, pair)
    assert np.array_equal(png, np.rint(direct.depth_mm).astype(np.uint16))
    assert np.array_equal(conf, direct.confidence)
    for name in ("registered", "guided"):
        assert (tmp_path / f"f/stages/{name}/0001.png").is_file()
    assert (tmp_path / "f/fuse.json").is_file()
    code, so, se = run_cli("fuse", out / "truth.json", out, "-o", tmp_path / "g", "--method", "recipe",
                           "--stage", "interpolated", "--stage", "segment", "--json")
    assert code == 0, se
    import json

    summary = json.loads(so)
    assert summary["method"] == "recipe" and summary["stereo"] is None
    assert list(summary["views"][0]["truth"]) == ["registered", "interpolated", "segment"]


def test_cli_fuse_errors(scene, run_cli, tmp_path):
    out, calib, reg, pair, frames = scene
    code, _, se = run_cli("fuse", out / "truth.json", out, "-o", tmp_path / "o1", "--stereo", "nosuch")
    assert code == 1 and se.count("\n") == 1 and "truth.json: no camera 'nosuch'" in se
    code, _, se = run_cli("fuse", out / "truth.json", out, "-o", tmp_path / "o2", "--method", "magic")
    assert code == 2 and "--method 'magic'" in se
    code, _, se = run_cli("fuse", out / "truth.json", out, "-o", tmp_path / "o3", "--stage", "bogus")
    assert code == 2


def test_watch_fuses_each_view_once_when_its_files_are_complete(scene, tmp_path):
    """Views land in a watched folder one file at a time (one truncated at first): each is fused
    once, after all its files are there and unchanged over two polls, with the numbers of the
    whole-set run, and a frame rate."""
    import shutil

    out, calib, reg, pair, frames = scene
    batch = {v["view"]: v for v in F.fuse_set(calib, out).views}
    w = tmp_path / "w"
    streams = [p.name for p in out.iterdir() if p.is_dir() and p.name != "truth"]
    for name in streams:
        (w / name).mkdir(parents=True)
    if (out / "rig.toml").is_file():
        shutil.copy(out / "rig.toml", w / "rig.toml")
    shutil.copytree(out / "truth", w / "truth")

    def put(stream, stem, *, truncate=False):
        src = next((out / stream).glob(f"{stem}.*"))
        data = src.read_bytes()
        (w / stream / src.name).write_bytes(data[: len(data) // 3] if truncate else data)

    other = [s for s in streams if s != "depth"]
    arrivals = [lambda: put("depth", "0000", truncate=True),        # poll 1 sees half a depth map
                lambda: [put(s, "0000") for s in other],              # poll 2: images; depth still changing?
                lambda: put("depth", "0000"),                         # poll 3: the depth complete
                lambda: None, lambda: None,
                lambda: [put(s, "0001") for s in streams], lambda: None, lambda: None]
    polls = []

    def fake_sleep(_s):  # the capture thread's pause between polls: the next file lands
        if len(polls) < len(arrivals):
            arrivals[len(polls)]()
        polls.append(1)

    got = []
    job = F.watch_fuse(calib, w, on_view=lambda v, fps: got.append((v.stem, fps)), sleep=fake_sleep,
                       iterations=len(arrivals) + 1)
    assert [s for s, _ in got] == ["0000", "0001"] and all(fps > 0 for _, fps in got)
    for v in job.views:
        assert v["coverage"] == batch[v["view"]]["coverage"]  # fused from the complete files
        assert v["truth"] == batch[v["view"]]["truth"]


def test_cli_fuse_watch(scene, run_cli, tmp_path):
    out, calib, reg, pair, frames = scene
    code, so, se = run_cli("fuse", out / "truth.json", out, "-o", tmp_path / "f", "--watch-iterations", "3",
                           "--watch-interval", "0")
    assert code == 0, se
    lines = [ln for ln in so.splitlines() if "frames/s" in ln]
    assert [ln.split(":")[0] for ln in lines] == ["0000", "0001"]
    assert (tmp_path / "f/0001.png").is_file() and (tmp_path / "f/fuse.json").is_file()
