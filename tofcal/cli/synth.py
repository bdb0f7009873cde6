"""`tofcal synth`: render a synthetic RGB-ToF capture set with known ground truth (tofcal.synth)."""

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


def register(app: typer.Typer) -> None:
    @app.command("synth", help="Render a synthetic RGB-ToF capture set (rgb/, ir/, depth/, rig.toml) "
                               "with its ground truth in truth.json.")
    def _cmd(
        out_dir: Path = typer.Argument(..., metavar="OUT", help="Folder to write the capture set into (must be empty)."),
        board: str = typer.Option("checkerboard:9x6:40", "--board", help="Board spec, e.g. checkerboard:9x6:40 "
                                  "or holes:8x8:70:40:800x600."),
        views: int = typer.Option(20, "--views", help="Number of views."),
        seed: int = typer.Option(0, "--seed", help="Random seed (same seed, same bytes)."),
        tof_size: str = typer.Option("320x240", "--tof-size", help="ToF image size WxH (intrinsics scale with it)."),
        rgb_size: str = typer.Option("1280x960", "--rgb-size", help="RGB image size WxH."),
        no_noise: bool = typer.Option(False, "--no-noise", help="Render without random noise, hot pixels or dropouts."),
        depth_kind: str = typer.Option("z", "--depth-kind", help="ToF depth: z (along the optical axis) or radial."),
        force: bool = typer.Option(False, "--force", help="Replace an earlier synthetic set in OUT (one with its truth.json; any other non-empty folder is refused)."),
    ) -> None:
        import time

        from ..synth import SynthConfig, check_out_dir, synthesize

        cfg = SynthConfig(board=board, n_views=views, seed=seed, rgb_size=parse_size(rgb_size, "--rgb-size"),
                          tof_size=parse_size(tof_size, "--tof-size"), noise=not no_noise,
                          depth_kind=depth_kind)
        check_out_dir(out_dir, force=force)
        info(f"synth: {cfg.n_views} views of {cfg.board_obj.spec}, RGB {cfg.rgb_size[0]}x{cfg.rgb_size[1]}, "
             f"ToF {cfg.tof_size[0]}x{cfg.tof_size[1]}, seed {cfg.seed}{'' if cfg.noise else ', no noise'}")
        t0, c0 = time.perf_counter(), time.process_time()
        with progress() as bar:
            task = bar.add_task("rendering", total=cfg.n_views)
            truth = synthesize(cfg, out_dir, force=force,
                               on_view=lambda done, total: bar.update(task, completed=done))
        wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        near, far = truth["synth"]["resolved"]["distance_mm"]
        dm = truth["depth_model"]
        out.print(f"{len(truth['views'])} views rendered in {wall_s:.1f} s ({cpu_s:.1f} s CPU); "
                  f"board distance {near:.0f}-{far:.0f} mm; true depth model z = {dm['scale']:g} * z_measured "
                  f"{dm['offset_mm']:+g} mm")
        for sub in ("rgb", "ir", "depth"):
            wrote(out_dir / sub)
        wrote(out_dir / "rig.toml")
        wrote(out_dir / "truth.json")
