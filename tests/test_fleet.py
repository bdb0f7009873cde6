"""The fleet view (tofcal.batch.fleet) on a store filled with known values, its HTML, and the CLI."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tofcal.batch.fleet import fleet_view, robust_z, write_fleet_report
from tofcal.batch.store import open_store
from tofcal.batch.units import Unit, input_hash, load_units
from tofcal.errors import InputError

N = 40
SIGMA = {"rgb_fx": 1.5, "rgb_cx": 2.0, "tof_tx_mm": 0.3, "tof_depth_offset_mm": 1.5}
DESIGN = {"rgb_fx": 500.0, "rgb_cx": 320.0, "tof_tx_mm": 38.0, "tof_depth_offset_mm": -6.0}
# planted outliers: 12 spread sigmas off (the robust sigma of 40 normal values is within
# +-40 % of the truth at 3 standard errors of the MAD (1.17 / sqrt(40) = 0.18), so their |z| >= 12 / 1.4
# = 8.6 > 5, and the largest of 40 good values (~2.5 sigma) stays at |z| <= 2.5 / 0.6 = 4.2 < 5)
OUTLIERS = {7: ("rgb_cx", 12.0), 19: ("tof_tx_mm", -12.0), 31: ("tof_depth_offset_mm", 12.0)}


def _fill(run: Path, *, drift: str | None = None, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    with open_store(run) as st:
        for i in range(N):
            metrics = {k: DESIGN[k] + rng.normal(0, s) for k, s in SIGMA.items()}
            if drift:  # 0.1 sigma per unit: 4 sigma over the run
                metrics[drift] += 0.1 * SIGMA[drift] * (i - N / 2)
            if i in OUTLIERS:
                k, n_sigma = OUTLIERS[i]
                metrics[k] += n_sigma * SIGMA[k]
            metrics["rgb_rms_px"] = 0.02  # not a calibrated parameter: never flagged
            status = "failed" if i == 3 else "done"
            gates = [{"metric": "capture_check", "passed": True}, {"metric": "tof.t_mm", "passed": i != 19}]
            st.write_unit({"id": f"u{i:03d}", "seq": i, "path": f"/line/u{i:03d}", "status": status,
                           "verdict": None if status == "failed" else ("fail" if i == 19 else "pass"),
                           "error": "x.png: unreadable or truncated image" if status == "failed" else None,
                           "gates": None if status == "failed" else gates,
                           "failed_gates": "tof.t_mm" if i == 19 else None,
                           "metrics": None if status == "failed" else metrics,
                           "std": {k: 0.1 * s for k, s in SIGMA.items()}})


def test_robust_z_median_mad_and_floor():
    x = np.array([1.0, 2.0, 3.0, 4.0, 100.0, np.nan])
    z, st = robust_z(x)
    assert st["median"] == 3.0 and st["mad"] == 1.0 and st["n"] == 5
    np.testing.assert_allclose(z[:5], (x[:5] - 3.0) / 1.4826)
    assert np.isnan(z[5])
    z2, st2 = robust_z(np.array([5.0, 5.0, 5.0, 5.0]), std_floor=0.5)  # no spread: the floor is the scale
    assert st2["scale"] == 0.5 and np.all(z2 == 0)


def test_fleet_flags_exactly_the_planted_outliers(tmp_path):
    _fill(tmp_path)
    s = fleet_view(tmp_path)
    want = {f"u{i:03d}" for i in OUTLIERS}
    assert set(s["flagged"]) == want
    for i, (k, _) in OUTLIERS.items():
        u = next(u for u in s["units"] if u["id"] == f"u{i:03d}")
        assert u["flags"] == [k] and u["joint_flag"]
    assert "rgb_rms_px" not in s["parameters"]
    assert set(s["joint"]["flagged"]) == want
    y = s["yield"]
    assert (y["units"], y["done"], y["failed"], y["passed"]) == (N, N - 1, 1, N - 2)
    assert y["gates"]["tof.t_mm"] == {"passed": N - 2, "failed": 1}
    assert s["drift"] == []


def test_fleet_trend_finds_a_drifting_parameter(tmp_path):
    _fill(tmp_path, drift="tof_depth_offset_mm", seed=1)
    s = fleet_view(tmp_path)
    assert s["drift"] == ["tof_depth_offset_mm"]
    tr = s["parameters"]["tof_depth_offset_mm"]["trend"]
    # Theil-Sen slope of 0.1 sigma per unit = 15 mm per 100 units, within the noise of 40 points
    assert tr["spearman_rho"] > 0.5 and tr["slope_per_100_units"] == pytest.approx(15.0, rel=0.25)


def test_fleet_report_html_and_cli(tmp_path, run_cli):
    import cv2

    run = tmp_path / "RUN"
    _fill(run)
    code, out, err = run_cli("fleet", run, "-o", tmp_path / "rep" / "fleet.html")
    assert code == 0, err
    assert "u007: gates" not in out and "u019: gates tof.t_mm; outlier tof_tx_mm, joint" in out
    html = (tmp_path / "rep" / "fleet.html").read_text()
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["schema"] == "tofcal.fleet" and len(summary["units"]) == N
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(imgs) == 3  # distributions, trends, yield
    for b in imgs:
        assert cv2.imdecode(np.frombuffer(base64.b64decode(b), np.uint8), cv2.IMREAD_COLOR) is not None
    assert html.count('<tr class="') >= N and 'id="units"' in html
    assert '<a href="../RUN/units/u000/report/report.html">u000</a>' in html  # relative to the page
    assert "u003" in html and "unreadable or truncated image" in html
    assert "http://" not in html and "https://" not in html  # self-contained


def test_fleet_of_a_folder_without_a_run_is_one_line_error(tmp_path, run_cli):
    code, out, err = run_cli("fleet", tmp_path)
    assert code == 1 and "no fleet.sqlite" in err and "Traceback" not in err


def test_units_from_folder_csv_json_and_their_errors(tmp_path):
    for name in ("b", "a"):
        (tmp_path / "line" / name / "rgb").mkdir(parents=True)
    (tmp_path / "line" / "notes").mkdir()  # no capture set: not a unit
    assert [u.id for u in load_units(tmp_path / "line")] == ["a", "b"]
    (tmp_path / "m.csv").write_text("id,path,rig_toml\nA,line/a,\nB,line/b,r.toml\n")
    (tmp_path / "r.toml").write_text('board = "checkerboard:9x6:40"\n')
    us = load_units(tmp_path / "m.csv")
    assert us[0] == Unit("A", (tmp_path / "line/a").absolute()) and us[1].rig_toml == (tmp_path / "r.toml").absolute()
    (tmp_path / "m.json").write_text(json.dumps([{"id": "A", "path": "line/a"}, {"id": "A", "path": "line/b"}]))
    with pytest.raises(InputError, match="given twice"):
        load_units(tmp_path / "m.json")
    (tmp_path / "bad.json").write_text(json.dumps([{"id": "../x", "path": "line/a"}]))
    with pytest.raises(InputError, match="not file-name safe"):
        load_units(tmp_path / "bad.json")
    (tmp_path / "gone.csv").write_text("id,path\nA,line/zz\n")
    with pytest.raises(InputError, match="no such capture-set folder"):
        load_units(tmp_path / "gone.csv")
    h = input_hash(us[0])
    assert input_hash(us[0]) == h
    (tmp_path / "line" / "a" / "rgb" / "0000.png").write_bytes(b"x")
    assert input_hash(us[0]) != h  # a new file changes the unit's input


def test_staged_set_uses_the_manifest_rig_toml(tmp_path):
    from tofcal.batch.unit import _staged_set
    from tofcal.capture import load_capture_set

    src = tmp_path / "set"
    (src / "rgb").mkdir(parents=True)
    (src / "rig.toml").write_text('board = "checkerboard:5x4:30"\n')
    (tmp_path / "r.toml").write_text('board = "checkerboard:9x6:40"\n')
    stage = _staged_set({"path": str(src), "rig_toml": str(tmp_path / "r.toml")}, tmp_path / "unit")
    assert load_capture_set(stage).config.board == "checkerboard:9x6:40"
    assert (stage / "rgb").resolve() == (src / "rgb").resolve()
    assert _staged_set({"path": str(src), "rig_toml": None}, tmp_path / "unit2") == src


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")
def test_fleet_report_in_chromium(tmp_path):
    """Every plot decodes, no console error, and the table sorts (column 6, joint D2, via #sort=6)."""
    run = tmp_path / "RUN"
    _fill(run)
    summary, (html, _) = write_fleet_report(run)
    profile = tmp_path / "profile"
    profile.mkdir()
    p = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                        f"--user-data-dir={profile}", "--virtual-time-budget=10000", "--dump-dom",
                        html.resolve().as_uri() + "#sort=6"], capture_output=True, text=True, timeout=120)
    m = re.search(r"<body([^>]*)>", p.stdout)
    assert m, p.stderr[-500:]
    attrs = dict(re.findall(r'data-([a-z-]+)="(-?\d+)"', m.group(1)))
    assert attrs.get("checked") == "1" and attrs.get("sorted") == "6"
    assert int(attrs["images-ok"]) == int(attrs["images-total"]) == 3
    assert int(attrs["console-errors"]) == 0
    order = re.findall(r'<tr class="[a-z]+" id="u-(u\d+)"', p.stdout)
    d2 = {u["id"]: (u["joint_d2"] if u["joint_d2"] is not None else -1) for u in summary["units"]}
    assert len(order) == N and [d2[u] for u in order] == sorted(d2[u] for u in order)


def test_synth_fleet_cli_plants_the_defects(tmp_path, run_cli):
    """synth --fleet: the defects land where fleet_truth.json says (tiny images: the truth file is what is tested)."""
    code, out, err = run_cli("synth", tmp_path / "line", "--fleet", "6", "--seed", "4", "--views", "5",
                             "--rgb-size", "320x240", "--tof-size", "120x90")
    assert code == 0, err
    t = json.loads((tmp_path / "line" / "fleet_truth.json").read_text())
    assert t["schema"] == "tofcal.fleet_truth" and len(t["units"]) == 6
    assert sorted(d for d in t["defects"].values()) == sorted(
        ["decentred_lens", "loose_tof_mount", "wrong_depth_offset", "too_few_views", "truncated_image"])
    design, spread = t["design"], t["spread"]
    for u in t["units"]:
        d, tr = u["defect"], u["truth"]
        n_views = len(list((tmp_path / "line" / u["id"] / "rgb").glob("*.png")))
        assert n_views == (4 if d == "too_few_views" else 5)
        # a planted defect is far outside the spread (> 6 sigma), a good unit inside it (the spread's
        # draws of 6 units stay within 6 sigma; the offsets are absolute, not scaled with the sizes)
        dcx = tr["rgb_cx"] - design["rgb_cx"]
        doff = tr["tof_depth_offset_mm"] - design["tof_depth_offset_mm"]
        dt = np.linalg.norm([tr[f"tof_t{a}_mm"] - design[f"tof_t{a}_mm"] for a in "xyz"])
        assert (abs(dcx - 28.0) < 6 * spread["rgb_centre_px"]) == (d == "decentred_lens")
        assert (abs(doff - 25.0) < 6 * spread["depth_offset_mm"]) == (d == "wrong_depth_offset")
        assert (dt > 6 * np.sqrt(3) * spread["mount_t_mm"]) == (d == "loose_tof_mount")
        if d == "truncated_image":
            from tofcal.capture import read_image

            with pytest.raises(InputError, match="truncated"):
                read_image(tmp_path / "line" / u["truncated_file"])
    code, out, err = run_cli("synth", tmp_path / "line2", "--fleet", "5")
    assert code == 1 and "need more than 5 units" in err
    code, out, err = run_cli("synth", tmp_path / "line3", "--fleet", "6", "--rig", "robot")
    assert code == 2 and "--fleet" in err
