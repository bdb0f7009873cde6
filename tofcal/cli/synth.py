"""`tofcal synth`: render a synthetic capture set with known ground truth (tofcal.synth, tofcal.synth_rigs)."""

from __future__ import annotations

import re
from pathlib import Path

import typer

from ._common import info, out, progress, wrote

_SIZE_RE = re.compile(r"^(\d+)[xX](\d+)$")


def parse_size(text: str, option: str) -> tuple[int, int]:
    """'WxH' -> (w, h); UsageError naming the option otherwise."""
    from ..errors import UsageError

    m = _SIZE_RE.match(text.strip())
    if not m:
        raise UsageError(f"{option}: expected WIDTHxHEIGHT in px (e.g. 320x240), got {text!r}")
    return int(m[1]), int(m[2])


_PAIR_SIZES = {"--rgb-size": "1280x960", "--tof-size": "320x240"}


def register(app: typer.Typer) -> None:
    @app.command("synth", help="Render a synthetic capture set with its ground truth in truth.json: the "
                               "RGB-ToF pair (rgb/, ir/, depth/), or --rig robot (left/, right/, ir/, depth/) "
                               "or phone (main/, wide/, ir/, depth/) with named cameras in rig.toml.")
    def _cmd(
        out_dir: Path = typer.Argument(..., metavar="OUT", help="Folder to write the capture set into (must be empty)."),
        rig: str = typer.Option("pair", "--rig", help="Rig: pair (RGB + ToF), robot (left, right colour + ToF) "
                                "or phone (main, fisheye ultra-wide, ToF)."),
        board: str = typer.Option("checkerboard:9x6:40", "--board", help="Board spec, e.g. checkerboard:9x6:40, "
                                  "holes:8x8:70:40:800x600, charuco:8x6:40:30:DICT_5X5_100 or aprilgrid:6x6:40:0.3."),
        partial: int = typer.Option(None, "--partial-views", help="How many of the views (the last) show the board "
                                    "a quarter to a half outside the reference camera's image (the pair's RGB, the "
                                    "robot's left, the phone's main; the other cameras see what they see; coded "
                                    "boards: charuco, aprilgrid; default: a quarter of the views for a coded board, "
                                    "0 otherwise)."),
        views: int = typer.Option(None, "--views", help="Number of views (default 20; 8 per unit with --fleet)."),
        seed: int = typer.Option(0, "--seed", help="Random seed (same seed, same bytes)."),
        tof_size: str = typer.Option(None, "--tof-size", help="pair only: ToF image size WxH, default 320x240 "
                                     "(intrinsics scale with it)."),
        rgb_size: str = typer.Option(None, "--rgb-size", help="pair only: RGB image size WxH, default 1280x960."),
        scale: float = typer.Option(1.0, "--scale", help="robot and phone only: every image size times this "
                                    "(intrinsics scaled), e.g. 0.2 renders the phone's 4000x3000 main camera "
                                    "at 800x600."),
        border_margin: float = typer.Option(10.0, "--border-margin", help="px the printed pattern stays inside "
                                            "an image that sees it (smaller values let small --scale sets place "
                                            "their views that miss a camera)."),
        no_noise: bool = typer.Option(False, "--no-noise", help="Render without random noise, hot pixels or dropouts."),
        depth_kind: str = typer.Option("z", "--depth-kind", help="ToF depth: z (along the optical axis) or radial."),
        force: bool = typer.Option(False, "--force", help="Replace an earlier synthetic set in OUT (one with its truth.json; any other non-empty folder is refused)."),
        scene: bool = typer.Option(False, "--scene", help="Render scenes instead of boards: a wall, planes, a box "
                                   "and spheres (depth edges, occlusions, textured and untextured surfaces, a "
                                   "patch too dark for the ToF), with the true z-depth of every camera in "
                                   "truth/<camera>/<stem>.npy (docs/synth.md, Scenes)."),
        ois: bool = typer.Option(False, "--ois", help="scenes: the reference colour camera (the phone's main) "
                                 "floats as an optically stabilized lens: every shot moves its principal point "
                                 "(up to +-20 px at 4000 px wide, scaled with --scale), focal length (+-0.5 %), "
                                 "k1 (+-0.01) and tilts it (up to +-0.3 deg); each shot's camera in "
                                 "truth/ois/<stem>.json, the offline calibration in calib.json (docs/synth.md, "
                                 "OIS)."),
        fleet: int = typer.Option(None, "--fleet", min=1, help="A production line instead of one set: N units of "
                                  "the pair rig in OUT/<unit_id>/ with unit-to-unit spread and planted defects "
                                  "(decentred lens, loose ToF mount, wrong depth offset, too few views, truncated "
                                  "image), listed in OUT/fleet_truth.json, with OUT/design.json and OUT/gates.toml "
                                  "(docs/batch.md). Default sizes 640x480 / 240x180."),
        no_defects: bool = typer.Option(False, "--no-defects", help="--fleet: plant no defects."),
        jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="--fleet: units rendered at once (processes)."),
        raw: bool = typer.Option(False, "--raw", help="also the ToF's raw four-bucket frames at 20 and 100 MHz "
                                 "in raw/<stem>.npy ((8, h, w) uint16, rig.toml [tof]) with the true radial "
                                 "distance in truth/raw/<stem>.npy and the mixed pixels in "
                                 "truth/raw_mixed/<stem>.npy (docs/synth.md, Raw ToF)."),
    ) -> None:
        import time

        from ..errors import UsageError
        from ..synth import SynthConfig, check_out_dir
        from ..synth_rigs import RIGS, RigSynthConfig, synthesize_rig

        if fleet is not None:
            if partial:
                raise UsageError("--partial-views: not with --fleet (units are seen whole)")
            return _fleet(out_dir, fleet, rig=rig, board=board, views=views, seed=seed, rgb_size=rgb_size,
                          tof_size=tof_size, no_noise=no_noise, depth_kind=depth_kind, force=force,
                          defects=not no_defects, jobs=jobs, scene=scene or ois, raw=raw, scale=scale)
        views = 20 if views is None else views
        if rig not in RIGS:
            raise UsageError(f"--rig: unknown rig {rig!r}; choose one of {', '.join(RIGS)}")
        if ois and not scene:
            raise UsageError("--ois: scenes only (add --scene)")
        if ois and rig == "pair":
            raise UsageError("--ois: the robot and phone rigs only (--rig phone)")
        sizes = {"--rgb-size": rgb_size, "--tof-size": tof_size}
        if rig != "pair":
            given = [k for k, v in sizes.items() if v is not None]
            if given:
                raise UsageError(f"{', '.join(given)}: pair only; the {rig} rig's sizes are fixed (use --scale)")
        elif scale != 1.0:
            raise UsageError("--scale: robot and phone only; the pair's sizes are --rgb-size and --tof-size")
        sz = {k: parse_size(v if v is not None else _PAIR_SIZES[k], k) for k, v in sizes.items()}
        from ..board import Board

        coded = Board.parse(board).coded
        if partial is None:
            partial = views // 4 if coded and not scene else 0
        if not 0 <= partial <= views:
            raise UsageError(f"--partial-views: must be between 0 and the {views} views, got {partial}")
        if partial and not coded:
            raise UsageError(f"--partial-views: a {Board.parse(board).kind} board must be seen whole; partial "
                             "views need a coded board (charuco, aprilgrid)")
        if partial and scene:
            raise UsageError("--partial-views: boards only, not with --scene")
        cfg = RigSynthConfig(rig=rig, scale=scale, synth=SynthConfig(
            board=board, n_views=views, seed=seed, rgb_size=sz["--rgb-size"], tof_size=sz["--tof-size"],
            noise=not no_noise, depth_kind=depth_kind, border_margin_px=border_margin, partial_views=partial))
        scfg = cfg.synth
        check_out_dir(out_dir, force=force)
        cameras, reference = cfg.cameras()
        what = ", ".join(f"{n} {c.model.width}x{c.model.height}" for n, c in cameras.items())
        subject = "scenes" if scene else f"of {scfg.board_obj.spec}"
        info(f"synth: {rig} rig, {scfg.n_views} views {subject}, {what}, seed {scfg.seed}"
             f"{'' if scfg.noise else ', no noise'}"
             + (f", {scfg.partial_views} partial views" if scfg.partial_views else ""))
        t0, c0 = time.perf_counter(), time.process_time()
        with progress() as bar:
            task = bar.add_task("rendering", total=scfg.n_views)
            if scene:
                from ..synth_scene import OisSpec, synthesize_scene

                from ..synth_raw import RawSpec

                truth = synthesize_scene(cfg, out_dir, force=force, ois=OisSpec() if ois else None,
                                         raw=RawSpec() if raw else None,
                                         on_view=lambda done, total: bar.update(task, completed=done))
            else:
                from ..synth_raw import RawSpec

                truth = synthesize_rig(cfg, out_dir, force=force, raw=RawSpec() if raw else None,
                                       on_view=lambda done, total: bar.update(task, completed=done))
        wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        if scene:
            dm = next(c["depth_model"] for c in truth["cameras"].values() if c["kind"] == "tof")
            out.print(f"{len(truth['views'])} scene views rendered in {wall_s:.1f} s ({cpu_s:.1f} s CPU); wall at "
                      f"{truth['synth']['resolved']['wall_distance_mm']:.0f} mm; true depth model z = "
                      f"{dm['scale']:g} * z_measured {dm['offset_mm']:+g} mm")
            for sub in dict.fromkeys(f.split("/")[0] for f in truth["files"]):
                wrote(out_dir / sub)
            if ois:
                o = truth["synth"]["ois"]
                info(f"synth: {o['camera']} floats (OIS): every shot's true camera in truth/ois/; calib.json is the "
                     "offline calibration to refine from")
            wrote(out_dir / "rig.toml")
            wrote(out_dir / "truth.json")
            if ois:
                wrote(out_dir / "calib.json")
            return
        near, far = truth["synth"]["resolved"]["distance_mm"]
        if rig == "pair":
            dm, folders = truth["depth_model"], ("rgb", "ir", "depth")
            seen = ""
        else:
            dm = next(c["depth_model"] for c in truth["cameras"].values() if c["kind"] == "tof")
            folders = tuple(dict.fromkeys(f.split("/")[0] for f in truth["files"]))
            missed = sum(len(v["visible"]) < len(cameras) for v in truth["views"])
            seen = f"; {missed} views miss a camera on purpose"
        out.print(f"{len(truth['views'])} views rendered in {wall_s:.1f} s ({cpu_s:.1f} s CPU); "
                  f"board distance {near:.0f}-{far:.0f} mm; true depth model z = {dm['scale']:g} * z_measured "
                  f"{dm['offset_mm']:+g} mm{seen}")
        for sub in folders + (("raw", "truth/raw", "truth/raw_mixed") if raw else ()):
            wrote(out_dir / sub)
        wrote(out_dir / "rig.toml")
        wrote(out_dir / "truth.json")


def _fleet(out_dir: Path, n: int, *, rig: str, board: str, views: int | None, seed: int, rgb_size: str | None,
           tof_size: str | None, no_noise: bool, depth_kind: str, force: bool, defects: bool, jobs: int,
           scene: bool, raw: bool, scale: float) -> None:
    """``synth --fleet N``: tofcal.synth_fleet.synthesize_fleet."""
    import sys
    import time
    from dataclasses import replace

    from ..errors import UsageError
    from ..synth_fleet import DEFECTS, FleetSynthConfig, synthesize_fleet

    if rig != "pair" or scene or raw or scale != 1.0:
        raise UsageError("--fleet: units are of the pair rig (no --rig, --scene, --ois, --raw or --scale)")
    base = FleetSynthConfig().synth
    sz = {"rgb_size": parse_size(rgb_size, "--rgb-size") if rgb_size else base.rgb_size,
          "tof_size": parse_size(tof_size, "--tof-size") if tof_size else base.tof_size}
    cfg = FleetSynthConfig(n_units=n, seed=seed, defects=DEFECTS if defects else (), synth=replace(
        base, board=board, n_views=8 if views is None else views, noise=not no_noise, depth_kind=depth_kind, **sz))
    info(f"synth: fleet of {n} units of the pair rig ({cfg.synth.rgb_size[0]}x{cfg.synth.rgb_size[1]} colour, "
         f"{cfg.synth.tof_size[0]}x{cfg.synth.tof_size[1]} ToF, {cfg.synth.n_views} views), seed {seed}, "
         f"{len(cfg.defects)} planted defects")
    t0 = time.perf_counter()
    with progress() as bar:
        task = bar.add_task("rendering units", total=n)
        truth = synthesize_fleet(cfg, out_dir, force=force, jobs=jobs, argv=sys.argv,
                                 on_unit=lambda done, total: bar.update(task, completed=done))
    out.print(f"{n} units rendered in {time.perf_counter() - t0:.1f} s; defects: "
              + (", ".join(f"{u} {d}" for u, d in truth["defects"].items()) or "none"))
    wrote(out_dir / "fleet_truth.json")
    wrote(out_dir / "design.json")
    wrote(out_dir / "gates.toml")
