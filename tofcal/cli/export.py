"""`tofcal export`: write a calibration in the formats other tools read (docs/formats.md).

Thin wrapper over :func:`tofcal.formats.export`; the input may be any file
:func:`tofcal.formats.load_any` reads, so this also converts between formats.
"""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("export", help="Export a calibration to OpenCV, ROS, mrcal, MATLAB, Kalibr or JSON "
                                "(docs/formats.md). Stereo formats: camera 1 = ToF, camera 2 = RGB; "
                                "a rig: every camera, pairs with the reference as camera 1.")
    def _cmd(
        calib: Path = typer.Argument(..., help="Calibration to export: tofcal results JSON, or any format "
                                               "tofcal reads (OpenCV, ROS, mrcal, MATLAB, Bouguet, Kalibr)."),
        fmt: str = typer.Option(..., "--format", "-f",
                                help="Output format: json, opencv, ros, mrcal, matlab, kalibr."),
        out_path: Path = typer.Option(..., "-o", "--out",
                                      help="Output file. Per-camera files are named <stem>_<camera> "
                                           "next to it (<stem>_tof, <stem>_rgb); the OpenCV stereo pair file "
                                           "is FILE itself, a rig's pairs <stem>_<reference>_<camera>."),
        camera: str = typer.Option("both", "--camera",
                                   help="Which camera: a camera of the file (rgb, tof, or a rig's camera "
                                        "name), or both / all for every camera."),
        rectify: bool = typer.Option(False, "--rectify",
                                     help="ros/opencv: add cv2.stereoRectify R/P (needs equal image sizes)."),
        force: bool = typer.Option(False, "--force", help="Replace existing output files."),
    ) -> None:
        from ..errors import UsageError
        from ..formats import FORMATS, export, load_any
        from ._common import wrote

        if fmt not in FORMATS:
            raise UsageError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
        from ..errors import InputError
        from ..formats import camera_choices

        results = load_any(calib)
        if camera not in camera_choices(results):
            raise UsageError(f"unknown camera {camera!r}; known: {', '.join(camera_choices(results))}")
        try:
            paths = export(results, fmt, out_path, camera=camera, rectify=rectify, force=force)
        except InputError as e:  # name the input when the message names neither file
            msg = str(e).removeprefix("results: ")
            if str(calib) in msg or str(out_path.parent / out_path.stem) in msg:
                raise
            raise InputError(f"{calib}: {msg}") from None
        for p in paths:
            wrote(p)
