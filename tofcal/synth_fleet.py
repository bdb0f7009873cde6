"""A synthetic production line: N units of one rig design with ground truth (``tofcal synth --fleet``).

Every unit is the RGB-ToF ``pair`` rig of :func:`tofcal.synth.true_rig` with its own
intrinsics, ToF mounting and depth model drawn around the design (the unit-to-unit
spread of :class:`FleetSpread`), rendered by :func:`tofcal.synth.synthesize` into
``OUT/<unit_id>/``. Some units carry a planted defect (:data:`DEFECTS`):

- ``decentred_lens``: the colour lens's principal point far off the design (+28, -18 px
  at 640x480, about 14 spread sigmas);
- ``loose_tof_mount``: the ToF moved by (4, -6, 3) mm and turned by 1.2 deg;
- ``wrong_depth_offset``: the ToF depth offset 25 mm off the design;
- ``too_few_views``: a set of 4 views (production limit: 6 usable views);
- ``truncated_image``: one colour image cut to half its bytes after rendering.

``OUT/fleet_truth.json`` lists every unit (id, defect or null, its true parameters),
``OUT/design.json`` is the design rig (a truth file, usable as the gates' baseline) and
``OUT/gates.toml`` gates that separate the defects from the spread
(docs/batch.md). Units are SMALL by default (8 views, 640x480 colour, 240x180 ToF,
supersampling 2 / 4) so one calibrates in a few seconds.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .errors import InputError
from .rig import DepthModel, Rig
from .synth import SynthConfig, true_rig

SCHEMA = "tofcal.fleet_truth"
DEFECTS = ("decentred_lens", "loose_tof_mount", "wrong_depth_offset", "too_few_views", "truncated_image")

#: what each planted defect changes (at the design's 640x480 / 240x180 sizes)
DECENTRE_PX = (28.0, -18.0)
LOOSE_T_MM = (4.0, -6.0, 3.0)
LOOSE_RVEC_DEG = (0.9, -0.6, 0.5)  # 1.2 deg
WRONG_OFFSET_MM = 25.0
FEW_VIEWS = 4


@dataclass(frozen=True)
class FleetSpread:
    """Unit-to-unit spread (one sigma) around the design (normal distributions).

    focal : relative, one factor per camera for fx and fy (plus ``aspect`` between them);
    centre_px : cx, cy per camera (colour, ToF); mount_t_mm / mount_deg : the ToF's
    mounting per axis; depth_offset_mm, depth_scale : the ToF depth model.
    """

    focal: float = 0.003
    aspect: float = 0.0003
    rgb_centre_px: float = 2.0
    tof_centre_px: float = 0.8
    mount_t_mm: float = 0.3
    mount_deg: float = 0.05
    depth_offset_mm: float = 1.5
    depth_scale: float = 3e-4

    def to_dict(self) -> dict[str, float]:
        from dataclasses import asdict

        return asdict(self)


@dataclass(frozen=True)
class FleetSynthConfig:
    """A synthetic fleet (same config => same images).

    n_units : units; seed : every random choice. defects : the defects to plant, each in one
    unit (default all of :data:`DEFECTS`; needs n_units > len(defects) so good units remain).
    synth : the per-unit capture (views, sizes, board, noise); its seed is replaced per unit.
    """

    n_units: int = 10
    seed: int = 0
    defects: tuple[str, ...] = DEFECTS
    spread: FleetSpread = field(default_factory=FleetSpread)
    synth: SynthConfig = field(default_factory=lambda: SynthConfig(
        n_views=8, rgb_size=(640, 480), tof_size=(240, 180), supersample=2, tof_supersample=4))

    def __post_init__(self) -> None:
        if int(self.n_units) < 1:
            raise InputError(f"synth --fleet: number of units must be at least 1, got {self.n_units}")
        bad = [d for d in self.defects if d not in DEFECTS]
        if bad:
            raise InputError(f"synth --fleet: unknown defect {bad[0]!r}; known: {', '.join(DEFECTS)}")
        if len(set(self.defects)) != len(self.defects):
            raise InputError("synth --fleet: a defect is listed twice")
        if self.defects and int(self.n_units) <= len(self.defects):
            raise InputError(f"synth --fleet: {len(self.defects)} planted defects need more than "
                             f"{len(self.defects)} units (good units must remain), got {self.n_units}")
        object.__setattr__(self, "n_units", int(self.n_units))
        object.__setattr__(self, "defects", tuple(self.defects))


def unit_id(i: int) -> str:
    return f"unit-{i:04d}"


def defect_positions(cfg: FleetSynthConfig) -> dict[int, str]:
    """{unit index: defect}: spread over the run order (never unit 0), fixed by the seed."""
    if not cfg.defects:
        return {}
    rng = np.random.default_rng([cfg.seed, 17, 0])
    idx = sorted(rng.choice(np.arange(1, cfg.n_units), size=len(cfg.defects), replace=False).tolist())
    order = rng.permutation(len(cfg.defects))
    return {int(i): cfg.defects[int(k)] for i, k in zip(idx, order)}


def unit_rig(cfg: FleetSynthConfig, i: int, defect: str | None) -> Rig:
    """The true rig of unit ``i``: the design plus its spread (stream (seed, 17, 1, i)) and defect."""
    from .geometry import R_from_rvec, rvec_from_R

    design = true_rig(cfg.synth)
    sp = cfg.spread
    rng = np.random.default_rng([cfg.seed, 17, 1, i])

    def lens(cam, centre_px: float, decentre=(0.0, 0.0)):
        f = 1.0 + rng.normal(0.0, sp.focal)
        a = rng.normal(0.0, sp.aspect)
        dc = rng.normal(0.0, centre_px, size=2)
        return cam.with_(fx=cam.fx * f * (1 + a / 2), fy=cam.fy * f * (1 - a / 2),
                         cx=cam.cx + dc[0] + decentre[0], cy=cam.cy + dc[1] + decentre[1])

    rgb = lens(design.rgb, sp.rgb_centre_px, DECENTRE_PX if defect == "decentred_lens" else (0.0, 0.0))
    tof = lens(design.tof, sp.tof_centre_px)
    rvec = rvec_from_R(design.R_rgb_tof) + np.radians(rng.normal(0.0, sp.mount_deg, size=3))
    t = design.t_rgb_tof_mm + rng.normal(0.0, sp.mount_t_mm, size=3)
    if defect == "loose_tof_mount":
        rvec = rvec + np.radians(LOOSE_RVEC_DEG)
        t = t + np.asarray(LOOSE_T_MM)
    dm = design.depth_model
    scale = float(dm.params[0]) + rng.normal(0.0, sp.depth_scale)
    offset = float(dm.params[1]) + rng.normal(0.0, sp.depth_offset_mm)
    if defect == "wrong_depth_offset":
        offset += WRONG_OFFSET_MM
    return Rig(rgb=rgb, tof=tof, R_rgb_tof=R_from_rvec(rvec), t_rgb_tof_mm=t,
               depth_model=DepthModel(scale=scale, offset_mm=offset), depth_kind=design.depth_kind)


def rig_params(rig: Rig) -> dict[str, float]:
    """The parameters a fleet is compared on, named as the batch store's columns
    (tofcal.batch.store): ``rgb_fx`` ... ``tof_cy``, ``tof_tx_mm`` ..., ``tof_rx_deg`` ...
    (rotation vector of the ToF -> RGB pose, deg), ``tof_depth_scale``, ``tof_depth_offset_mm``."""
    from .geometry import rvec_from_R

    out: dict[str, float] = {}
    for name, cam in (("rgb", rig.rgb), ("tof", rig.tof)):
        out.update({f"{name}_fx": cam.fx, f"{name}_fy": cam.fy, f"{name}_cx": cam.cx, f"{name}_cy": cam.cy})
    for ax, v in zip("xyz", rig.t_rgb_tof_mm):
        out[f"tof_t{ax}_mm"] = float(v)
    for ax, v in zip("xyz", np.degrees(rvec_from_R(rig.R_rgb_tof))):
        out[f"tof_r{ax}_deg"] = float(v)
    out["tof_depth_scale"] = float(rig.depth_model.params[0])
    out["tof_depth_offset_mm"] = float(rig.depth_model.params[1])
    return {k: float(v) for k, v in out.items()}


def _render_unit(args: tuple) -> dict[str, Any]:
    cfg, i, defect, out_dir, force = args
    from .synth import synthesize

    scfg = replace(cfg.synth, seed=int(np.random.default_rng([cfg.seed, 17, 2, i]).integers(2**31)),
                   n_views=FEW_VIEWS if defect == "too_few_views" else cfg.synth.n_views)
    rig = unit_rig(cfg, i, defect)
    uid = unit_id(i)
    folder = Path(out_dir) / uid
    synthesize(scfg, folder, force=force, rig=rig)
    entry: dict[str, Any] = {"id": uid, "path": uid, "defect": defect, "n_views": scfg.n_views,
                             "seed": scfg.seed, "truth": rig_params(rig)}
    if defect == "truncated_image":
        victim = folder / "rgb" / f"{scfg.n_views // 2:04d}.png"
        data = victim.read_bytes()
        victim.write_bytes(data[: len(data) // 2])
        entry["truncated_file"] = f"{uid}/rgb/{victim.name}"
    return entry


def gates_toml() -> str:
    """The fleet's production gates against the design (``design.json``), each limit well
    outside the unit-to-unit spread plus the calibration's own noise (docs/batch.md)."""
    return (
        "# Production gates of `tofcal synth --fleet` units against the design rig (docs/batch.md).\n"
        "# Spread (1 sigma): colour centre 2 px, ToF mount 0.3 mm / 0.05 deg per axis,\n"
        "# depth offset 1.5 mm; each limit is 5-7 sigma of spread plus estimation noise.\n"
        'baseline = "design.json"\n'
        "# against the baseline\n"
        "fail_if = [\n"
        '  "rgb.cx>14", "rgb.cy>14",\n'
        '  "tof.t_mm>3",\n'
        '  "tof.r_deg>0.5",\n'
        '  "tof.depth_offset_mm>10",\n'
        "]\n"
        "# absolute limits, no baseline\n"
        'fail_if_absolute = ["rms_px>0.5"]\n'
        "\n"
        "# capture-check limits for production sets of 8 views (the defaults want 11 or more):\n"
        "# 8 stratified views cover 60-67 % of the images here, a 4-view set about 25 %\n"
        "[check]\n"
        "pairs_fail = 6\n"
        "pairs_warn = 8\n"
        "coverage_fail = 0.45\n"
    )


def synthesize_fleet(cfg: FleetSynthConfig, out_dir: str | os.PathLike, *, force: bool = False,
                     jobs: int = 1, on_unit: Callable[[int, int], None] | None = None,
                     argv: list[str] | None = None) -> dict[str, Any]:
    """Render the fleet of ``cfg`` into ``out_dir``; returns the fleet truth written.

    Writes ``OUT/<unit_id>/`` (one capture set per unit, :func:`tofcal.synth.synthesize`
    with the unit's rig), ``OUT/fleet_truth.json``, ``OUT/design.json`` and
    ``OUT/gates.toml``. ``jobs`` units are rendered at once (processes). Refuses a non-empty
    ``out_dir`` unless ``force`` and it holds an earlier fleet (fleet_truth.json).
    """
    from .formats.results import provenance, read_json, write_json_atomic, write_results, write_text_atomic
    from .synth import truth_dict

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            raise InputError(f"{out_dir}: exists and is not empty (use --force to replace the fleet there)")
        try:
            earlier = read_json(out_dir / "fleet_truth.json")
        except InputError:
            earlier = None
        if not isinstance(earlier, dict) or earlier.get("schema") != SCHEMA:
            raise InputError(f"{out_dir}: not a tofcal synthetic fleet (no fleet_truth.json); refusing to "
                             "replace it even with --force")
    out_dir.mkdir(parents=True, exist_ok=True)
    where = defect_positions(cfg)
    tasks = [(cfg, i, where.get(i), str(out_dir), force) for i in range(cfg.n_units)]
    units: list[dict[str, Any]] = []
    if jobs <= 1 or len(tasks) <= 1:
        for k, t in enumerate(tasks):
            units.append(_render_unit(t))
            if on_unit is not None:
                on_unit(k + 1, len(tasks))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=mp.get_context("spawn")) as ex:
            for k, u in enumerate(ex.map(_render_unit, tasks)):
                units.append(u)
                if on_unit is not None:
                    on_unit(k + 1, len(tasks))
    design = true_rig(cfg.synth)
    d = truth_dict(cfg.synth, design, [])  # the design: cameras, pose and depth model, no views
    d["provenance"] = provenance(options={"design_of": "tofcal synth --fleet"}, argv=argv)
    write_results(out_dir / "design.json", d)
    write_text_atomic(out_dir / "gates.toml", gates_toml())
    truth = {"schema": SCHEMA, "schema_version": 1, "n_units": cfg.n_units, "seed": cfg.seed,
             "defects": {u["id"]: u["defect"] for u in units if u["defect"]},
             "design": rig_params(design), "spread": cfg.spread.to_dict(),
             "planted": {"decentre_px": list(DECENTRE_PX), "loose_t_mm": list(LOOSE_T_MM),
                         "loose_rvec_deg": list(LOOSE_RVEC_DEG), "wrong_offset_mm": WRONG_OFFSET_MM,
                         "few_views": FEW_VIEWS},
             "synth": cfg.synth.to_dict(), "units": units,
             "provenance": provenance(options={"n_units": cfg.n_units, "seed": cfg.seed,
                                               "defects": list(cfg.defects)}, argv=argv)}
    write_json_atomic(out_dir / "fleet_truth.json", truth)
    return truth
