"""`tofcal pattern SPEC -o FILE.svg|.pdf`: a printable board or hole-plate template at true scale."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("pattern", help=(
        "Write a printable checkerboard sheet or a hole-plate drilling / laser-cut template "
        "(SVG or PDF) at true scale, with its spec, sizes and a 100 mm scale bar. "
        "SPEC: checkerboard:COLSxROWS:SQUARE_MM (inner corners), "
        "holes:COLSxROWS:PITCH_MM:DIAMETER_MM:PLATE_WxH_MM, "
        "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT[:legacy] (squares) or aprilgrid:COLSxROWS:TAG_MM:SPACING (tags)."))
    def _cmd(
        spec: str = typer.Argument(..., help="Board spec, e.g. checkerboard:9x6:40, holes:8x8:70:40:800x600, "
                                  "charuco:8x6:40:30:DICT_5X5_100 or aprilgrid:6x6:40:0.3."),
        output: Path = typer.Option(..., "--output", "-o", help="Output file, .svg or .pdf."),
        page: str = typer.Option("auto", "--page",
                                 help="Paper: auto (smallest ISO A sheet that fits), fit (pattern plus margins), or A4..A0."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output file."),
    ) -> None:
        from ..board import Board
        from ..pattern import write_pattern
        from ._common import out, wrote

        sheet = write_pattern(Board.parse(spec), output, page=page, force=force)
        out.print(sheet.summary, markup=False)
        wrote(output)
