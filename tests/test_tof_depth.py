"""Raw ToF to depth (tofcal.depth.tof, tofcal tof-depth, synth --raw): decoding, joint unwrapping,
the confidence against the truth, and tolerances derived from the injected noise."""

from __future__ import annotations


import numpy as np
import pytest
from scipy.stats import spearmanr

from tofcal.depth.tof import (C_MM_PER_S, TofDepthOptions, ambiguity_range_mm, decode_raw, encode_raw,
                              estimate_noise, tof_depth, unwrap)
from tofcal.errors import InputError

READ = 3.0  # injected read noise (raw counts); shot noise variance = the sample value (gain 1)


def _noisy(q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return q + rng.standard_normal(q.shape) * np.sqrt(np.clip(q, 0, None) + READ ** 2)


def _limit_mm(amplitude_hi: np.ndarray, offset: np.ndarray, f_hi_mhz: float) -> np.ndarray:
    """The four-bucket noise limit at the highest frequency from the injected noise:
    sigma_phi = sigma_Q / (sqrt(2) A), sigma_d = c sigma_phi / (4 pi f)."""
    sigma_q = np.sqrt(offset + READ ** 2)
    return C_MM_PER_S * sigma_q / (np.sqrt(2) * amplitude_hi) / (4 * np.pi * f_hi_mhz * 1e6)


def _scene(freqs, offs, ratios, *, seed=0, h=96, w=120, s=4):
    """A staircase of tilted planes from 0.5 m to 4.7 m (beyond the 100 MHz range) with rows of
    reflectance 0.3 .. 1, rendered s x s sub-samples per pixel with phasor sums (mixed pixels at
    the steps). Returns (raw (4F, h, w), truth radial mm, mixed bool, A_hi, B)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h * s, 0:w * s] / s
    step = np.clip(np.floor((xx - 0.5) / (w / 6)), 0, 5).astype(int)  # steps mid-pixel: mixed pixels
    base = np.array([500.0, 1100.0, 1800.0, 2600.0, 3500.0, 4400.0])[step]
    d = base + 2.0 * (xx % (w / 6)) + 1.5 * yy
    refl = 0.3 + 0.7 * (np.floor(yy / (h / 6)) / 5.0)
    a = 3.0e9 * refl / d ** 2
    f = np.asarray(freqs, float)
    amp = a.reshape(h, s, w, s).mean(axis=(1, 3))
    truth = (a * d).reshape(h, s, w, s).mean(axis=(1, 3)) / amp
    spread = d.reshape(h, s, w, s)
    mixed = (spread.max(axis=(1, 3)) - spread.min(axis=(1, 3))) > 50.0
    A = np.empty((len(f), h, w))
    phase = np.empty((len(f), h, w))
    for i, fi in enumerate(f):
        z = (a * np.exp(1j * 4 * np.pi * fi * 1e6 * d / C_MM_PER_S)).reshape(h, s, w, s).mean(axis=(1, 3))
        A[i], phase[i] = ratios[i] * np.abs(z), np.angle(z)
    B = amp + 20.0
    theta = np.deg2rad([0, 90, 180, 270])
    q = B[None, None] + A[:, None] * np.cos(phase[:, None] + np.asarray(offs)[:, None, None, None]
                                             + theta[None, :, None, None])
    q = _noisy(q.reshape(4 * len(f), h, w), rng)
    return q, truth, mixed, A[int(np.argmax(f))], B


def _score(res, truth, mixed, A_hi, B, f_hi):
    err = res.depth_mm - truth
    valid = res.valid
    wrong = valid & (np.abs(err) > ambiguity_range_mm(f_hi) / 2)
    hi = res.confidence > 0.5
    clean = ~mixed
    ok = hi & clean & ~wrong
    lim = _limit_mm(A_hi, B, f_hi)
    return {"wrong_hi": (wrong & hi).sum() / max(hi.sum(), 1), "wrong_all": wrong.sum() / valid.sum(),
            "clean_hi": (hi & clean).sum() / clean.sum(),
            "ratio": float(np.sqrt(np.mean((err[ok] / lim[ok]) ** 2))),
            "spearman": float(spearmanr(np.abs(err[valid]), res.confidence[valid]).statistic),
            "n_wrong": int(wrong.sum())}


# --- decoding ------------------------------------------------------------------------------

def test_decode_round_trip_and_conventions():
    rng = np.random.default_rng(1)
    d = rng.uniform(100, 7000, (7, 9))
    A = rng.uniform(10, 500, (2, 7, 9))
    B = A.max(axis=0) + rng.uniform(0, 50, (7, 9))
    off = (0.3, -2.0)
    q = encode_raw(d, A, B, frequencies_mhz=(20, 100), phase_offset_rad=off)
    assert q.shape == (8, 7, 9)
    ph = decode_raw(q, n_frequencies=2, phase_offset_rad=off)
    np.testing.assert_allclose(ph.amplitude, A, rtol=1e-10)
    np.testing.assert_allclose(ph.offset, np.broadcast_to(B, (2, 7, 9)), rtol=1e-12)
    assert np.abs(ph.residual).max() < 1e-9
    for i, f in enumerate((20, 100)):
        want = np.mod(4 * np.pi * f * 1e6 * d / C_MM_PER_S, 2 * np.pi)
        diff = np.angle(np.exp(1j * (ph.phase[i] - want)))
        assert np.abs(diff).max() < 1e-9
    # the documented formulas: phi = atan2(Q3 - Q1, Q0 - Q2), A = hypot(...) / 2
    phi0 = np.arctan2(q[3] - q[1], q[0] - q[2])
    np.testing.assert_allclose(np.angle(np.exp(1j * (phi0 - off[0] - ph.phase[0]))), 0, atol=1e-9)
    np.testing.assert_allclose(np.hypot(q[3] - q[1], q[0] - q[2]) / 2, A[0], rtol=1e-10)
    # the opposite sign and another order are a bucket_phases_deg option, not code
    flipped = encode_raw(d, A, B, frequencies_mhz=(20, 100), phase_offset_rad=off,
                         bucket_phases_deg=(0, -90, -180, -270))
    reordered = flipped.reshape(2, 4, 7, 9)[:, [2, 0, 3, 1]].reshape(8, 7, 9)
    ph2 = decode_raw(reordered, n_frequencies=2, phase_offset_rad=off, bucket_phases_deg=(-180, 0, -270, -90))
    np.testing.assert_allclose(np.angle(np.exp(1j * (ph2.phase - ph.phase))), 0, atol=1e-9)
    np.testing.assert_allclose(ph2.amplitude, A, rtol=1e-10)


def test_decode_rejects_bad_shapes_and_buckets():
    with pytest.raises(InputError, match=r"\(8, H, W\)"):
        decode_raw(np.zeros((6, 4, 4)), n_frequencies=2)
    with pytest.raises(InputError, match="bucket phases"):
        decode_raw(np.zeros((8, 4, 4)), n_frequencies=2, bucket_phases_deg=(0, 90, 180, 180))
    with pytest.raises(InputError, match="raw.npy: raw frames must be"):
        tof_depth(np.zeros((8, 4)), source="raw.npy")
    with pytest.raises(InputError, match="one value per frequency"):
        TofDepthOptions(frequencies_mhz=(20, 100), phase_offset_rad=(0.1,))


def test_noise_model_fitted_to_the_bucket_residual():
    rng = np.random.default_rng(2)
    d = rng.uniform(500, 3000, (200, 200))
    B = rng.uniform(50, 2000, (200, 200))
    q = _noisy(encode_raw(d, 0.4 * B, B, frequencies_mhz=(20, 100)), rng)
    nm = estimate_noise(decode_raw(q, n_frequencies=2))
    # 80 000 samples: the gain (true 1) to ~1 %, the read noise (true 3) to ~15 %
    assert abs(nm.gain - 1.0) < 0.03
    assert abs(nm.read_noise - READ) < 0.6


# --- unwrapping and confidence ----------------------------------------------------------------

def test_two_frequencies_against_truth_and_noise_limit():
    f, off = (20.0, 100.0), (0.7, -0.4)
    q, truth, mixed, A_hi, B = _scene(f, off, (0.4, 1.0), seed=3)
    res = tof_depth(q, TofDepthOptions(frequencies_mhz=f, phase_offset_rad=off))
    s = _score(res, truth, mixed, A_hi, B, 100.0)
    assert (truth > ambiguity_range_mm(100)).mean() > 0.5  # most of the scene is beyond one 100 MHz wrap
    assert s["n_wrong"] > 0                                 # the scene does produce wrong wraps ...
    assert s["wrong_hi"] <= 1e-3                            # ... and the confidence flags them
    assert s["clean_hi"] >= 0.80
    assert 0.8 <= s["ratio"] <= 1.3, s                      # at the 100 MHz noise limit
    assert s["spearman"] <= -0.4, s
    # mixed pixels get lower confidence than clean ones
    assert np.median(res.confidence[mixed & res.valid]) < 0.5 < np.median(res.confidence[~mixed & res.valid])


def test_baseline_nearest_integer_unwrap_has_no_confidence_to_drop_wrong_wraps():
    """The obvious method: n = round((d_20 - d_100 wrapped) / R_100). Same wrap choice as the
    joint one for two frequencies, so the same wrong wraps, but nothing tells them apart."""
    f, off = (20.0, 100.0), (0.7, -0.4)
    q, truth, mixed, A_hi, B = _scene(f, off, (0.4, 1.0), seed=4)
    ph = decode_raw(q, n_frequencies=2, phase_offset_rad=off)
    R20, R100 = ambiguity_range_mm(20), ambiguity_range_mm(100)
    d20 = ph.phase[0] / (2 * np.pi) * R20
    frac = ph.phase[1] / (2 * np.pi)
    d_base = (frac + np.rint(d20 / R100 - frac)) * R100
    wrong_base = np.abs(d_base - truth) > R100 / 2
    res = tof_depth(q, TofDepthOptions(frequencies_mhz=f, phase_offset_rad=off))
    s = _score(res, truth, mixed, A_hi, B, 100.0)
    assert wrong_base.mean() > 2e-3
    assert s["wrong_hi"] < wrong_base.mean() / 10
    # the joint estimate also averages the 20 MHz distance in: never worse than the baseline's
    ok = (res.confidence > 0.5) & ~mixed & ~wrong_base
    assert np.sqrt(np.mean((res.depth_mm - truth)[ok] ** 2)) <= np.sqrt(np.mean((d_base - truth)[ok] ** 2)) * 1.01


def test_three_frequencies_not_integer_multiples_chosen_jointly():
    """80, 100 and 130 MHz: no pair reaches the scene's 4.7 m on its own lowest frequency
    (80 MHz wraps at 1.87 m) and none is a multiple of another; common range c / (2 * 10 MHz)."""
    f, off = (80.0, 100.0, 130.0), (0.2, -0.4, 1.1)
    q, truth, mixed, A_hi, B = _scene(f, off, (1.0, 1.0, 1.0), seed=5)
    res = tof_depth(q, TofDepthOptions(frequencies_mhz=f, phase_offset_rad=off, max_distance_mm=7500))
    s = _score(res, truth, mixed, A_hi, B, 130.0)
    assert s["wrong_hi"] <= 1e-3
    assert s["clean_hi"] >= 0.80
    assert s["ratio"] <= 1.0  # three frequencies average below the single-frequency limit
    # a nearest-integer unwrap of 130 MHz by 80 MHz alone cannot reach beyond 1.87 m
    ph = decode_raw(q, n_frequencies=3, phase_offset_rad=off)
    d80 = ph.phase[0] / (2 * np.pi) * ambiguity_range_mm(80)
    assert (np.abs(d80 - truth) > 500).mean() > 0.5


def test_unwrap_picks_the_joint_candidate_exactly_without_noise():
    d = np.linspace(50, 7400, 500).reshape(1, 500)
    f = (20.0, 100.0)
    phase = np.stack([np.mod(4 * np.pi * x * 1e6 * d / C_MM_PER_S, 2 * np.pi) for x in f])
    u = unwrap(phase, np.full(phase.shape, 0.01), frequencies_mhz=f)
    np.testing.assert_allclose(u.distance_mm, d, atol=1e-6)
    assert u.chi2.max() < 1e-6
    assert (u.wrap_risk < 1e-12).all()


def test_amplitude_floor_gives_dead_pixels_no_depth():
    rng = np.random.default_rng(6)
    d = np.full((40, 40), 1200.0)
    A = np.full((40, 40), 300.0)
    A[:20] = 0.0  # dead: offset only
    q = _noisy(encode_raw(d, A, 400.0, frequencies_mhz=(20, 100)), rng)
    res = tof_depth(q, TofDepthOptions())
    assert not res.valid[:20].any() and (res.confidence[:20] == 0).all()
    assert res.valid[20:].mean() > 0.99


def test_z_depth_from_rays():
    d = np.full((10, 12), 2000.0)
    q = encode_raw(d, 500.0, 600.0, frequencies_mhz=(20, 100))
    rays = np.dstack([np.full((10, 12), 0.3), np.full((10, 12), -0.4), np.ones((10, 12))])
    res = tof_depth(q, TofDepthOptions(read_noise=3.0, noise_gain=1.0), rays=rays)
    assert res.depth_kind == "z"
    np.testing.assert_allclose(res.depth_mm, 2000.0 / np.sqrt(1.25), rtol=1e-9)


def test_speed_one_vga_shot():
    import time

    rng = np.random.default_rng(7)
    q = rng.integers(100, 2000, (8, 480, 640)).astype(np.uint16)
    t0 = time.process_time()
    tof_depth(q, TofDepthOptions())
    assert time.process_time() - t0 < 3.0  # vectorized: ~0.43 s CPU measured


# --- the synthetic rig ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def raw_set(tmp_path_factory):
    from tofcal.synth import SynthConfig, synthesize
    from tofcal.synth_raw import RawSpec

    out = tmp_path_factory.mktemp("raw_set")
    cfg = SynthConfig(n_views=4, seed=1, rgb_size=(320, 240), tof_size=(160, 120), depth_kind="radial")
    return out, synthesize(cfg, out, raw=RawSpec())


def test_synth_raw_truth_and_decoding(raw_set):
    from tofcal.capture import load_capture_set
    from tofcal.depth_model import DepthModel

    out, truth = raw_set
    cs = load_capture_set(out)
    assert cs.config.tof is not None and cs.config.tof.frequencies_mhz == (20.0, 100.0)
    assert not cs.problems
    dm = DepthModel.from_dict(truth["depth_model"])
    spec = truth["raw"]
    opt = TofDepthOptions(frequencies_mhz=spec["frequencies_mhz"], phase_offset_rad=spec["phase_offset_rad"])
    errs, conf, mix, val = [], [], [], []
    for p in sorted((out / "raw").glob("*.npy")):
        q = np.load(p)
        assert q.shape == (8, 120, 160) and q.dtype == np.uint16
        r = tof_depth(q, opt)
        radial = np.load(out / "truth" / "raw" / p.name)
        assert (radial > ambiguity_range_mm(100)).any()  # the wall is beyond the 100 MHz range
        errs.append(r.depth_mm - dm.measured_from_true(radial.astype(float)))
        conf.append(r.confidence)
        mix.append(np.load(out / "truth" / "raw_mixed" / p.name))
        val.append(r.valid)
    e, c, m, v = map(np.concatenate, (errs, conf, mix, val))
    wrong = v & (np.abs(e) > ambiguity_range_mm(100) / 2)
    hi = c > 0.5
    assert wrong.sum() > 0 and (wrong & hi).sum() / hi.sum() <= 1e-3
    assert (hi & ~m).sum() / (~m).sum() >= 0.80
    assert m.mean() > 0.01  # mixed pixels at the board's edges


# --- the CLI -----------------------------------------------------------------------------------

def test_cli_tof_depth_writes_a_capture_set(raw_set, tmp_path, run_cli):
    import cv2

    from tofcal.capture import load_capture_set, read_depth

    src, truth = raw_set
    out = tmp_path / "out"
    code, stdout, stderr = run_cli("tof-depth", src, "-o", out, "--jobs", "2")
    assert code == 0, stderr
    assert "4 shots decoded" in stdout and f"Wrote {out / 'rig.toml'}" in stderr
    assert sorted(p.name for p in out.iterdir()) == ["confidence", "depth", "ir", "rig.toml"]
    cs = load_capture_set(out)
    assert cs.config.depth_kind == "radial" and cs.config.board == truth["board"]["spec"] and not cs.problems
    assert len(cs.paired("ir", "depth")) == 4
    stem = "0002"
    conf = cv2.imread(str(out / "confidence" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(out / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    ir = cv2.imread(str(out / "ir" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    assert conf.dtype == depth.dtype == ir.dtype == np.uint16 and conf.shape == (120, 160)
    assert ((depth == 0) <= (conf == 0)).all()  # no depth, no confidence
    # the library's result, written as documented
    spec = truth["raw"]
    r = tof_depth(np.load(src / "raw" / f"{stem}.npy"),
                  TofDepthOptions(frequencies_mhz=spec["frequencies_mhz"], phase_offset_rad=spec["phase_offset_rad"]))
    np.testing.assert_array_equal(conf, np.rint(r.confidence * 65535).astype(np.uint16))
    d = read_depth(out / "depth" / f"{stem}.png")
    assert np.nanmax(np.abs(d - r.depth_mm)) <= 0.5
    # z-depth with the true ToF intrinsics: radial / ||(x_n, y_n, 1)||
    outz = tmp_path / "outz"
    code, _, stderr = run_cli("tof-depth", src, "-o", outz, "--depth-kind", "z", "--calib", src / "truth.json")
    assert code == 0, stderr
    assert load_capture_set(outz).config.depth_kind == "z"
    dz = read_depth(outz / "depth" / f"{stem}.png")
    both = np.isfinite(dz) & np.isfinite(d)
    assert both.mean() > 0.9
    assert (dz[both] <= d[both] + 0.5).all() and (d[both] - dz[both]).max() > 20  # z < radial off-axis


@pytest.mark.parametrize("case", ["shape", "dtype", "frequencies", "no_tof"])
def test_cli_bad_input_one_line_no_outputs(raw_set, tmp_path, run_cli, case):
    import shutil

    src = tmp_path / "set"
    (src / "raw").mkdir(parents=True)
    good = np.load(raw_set[0] / "raw" / "0000.npy")
    np.save(src / "raw" / "0000.npy", good)
    toml = (raw_set[0] / "rig.toml").read_text()
    bad = src / "raw" / "0001.npy"
    if case == "shape":
        np.save(bad, good[:6])
        want = f"{bad}: raw frames must be (8, H, W)"
    elif case == "dtype":
        np.save(bad, good.astype(np.int32))
        want = f"{bad}: raw frames must be float32 or uint16, got int32"
    elif case == "frequencies":
        toml = toml.replace("frequencies_mhz = [20, 100]\n", "")
        want = f"{src / 'rig.toml'}: field 'tof.frequencies_mhz' is missing"
    else:
        toml = toml.split("[tof]")[0].replace("# raw four-bucket", "#")
        want = f"{src / 'rig.toml'}: no [tof] table"
    (src / "rig.toml").write_text(toml)
    if not bad.exists():
        shutil.copy(src / "raw" / "0000.npy", bad)
    out = tmp_path / "out"
    code, stdout, stderr = run_cli("tof-depth", src, "-o", out)
    assert code == 1
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tofcal: error: ") and want in lines[0], stderr
    assert not out.exists()


def test_cli_usage_errors(raw_set, tmp_path, run_cli):
    code, _, stderr = run_cli("tof-depth", raw_set[0], "-o", tmp_path / "o", "--depth-kind", "z")
    assert code == 2 and "--calib" in stderr
    code, _, stderr = run_cli("tof-depth", raw_set[0], "-o", raw_set[0] / "raw" / "x")
    assert code == 1 and "inside its raw/" in stderr
    assert not (raw_set[0] / "raw" / "x").exists()


def test_synth_raw_on_the_robot_rig(tmp_path):
    """`synth --rig robot --raw`: the ToF camera's raw frames (at its own pose in the rig),
    the rig.toml [tof] table and the truth, decoded with the same guarantees as the pair's."""
    from tofcal.capture import load_capture_set
    from tofcal.depth_model import DepthModel
    from tofcal.synth import SynthConfig
    from tofcal.synth_raw import RawSpec
    from tofcal.synth_rigs import RigSynthConfig, synthesize_rig

    cfg = RigSynthConfig(rig="robot", scale=0.5, synth=SynthConfig(n_views=3, seed=2, border_margin_px=5.0,
                                                                   depth_kind="radial"))
    truth = synthesize_rig(cfg, tmp_path / "rr", raw=RawSpec())
    cs = load_capture_set(tmp_path / "rr")
    assert cs.named and cs.config.tof is not None and not cs.problems
    tof = truth["cameras"]["tof"]
    w, h = tof["image_size"]
    dm = DepthModel.from_dict(tof["depth_model"])
    spec = truth["raw"]
    opt = TofDepthOptions(frequencies_mhz=spec["frequencies_mhz"], phase_offset_rad=spec["phase_offset_rad"])
    e, c, v = [], [], []
    for p in sorted((tmp_path / "rr" / "raw").glob("*.npy")):
        q = np.load(p)
        assert q.shape == (8, h, w)
        r = tof_depth(q, opt)
        e.append(r.depth_mm - dm.measured_from_true(np.load(tmp_path / "rr" / "truth" / "raw" / p.name).astype(float)))
        c.append(r.confidence)
        v.append(r.valid)
    e, c, v = map(np.concatenate, (e, c, v))
    hi = c > 0.5
    assert hi.mean() > 0.5 and (v & hi & (np.abs(e) > ambiguity_range_mm(100) / 2)).sum() == 0
