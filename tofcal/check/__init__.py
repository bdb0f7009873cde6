"""capture-check: tell the user, before calibrating, whether the captures are good enough.

Per view (:func:`check_view`): board found in RGB / IR / depth, IR range, contrast,
saturation and no-signal on the board, sharpness, RGB exposure, depth validity and
flatness on the board, board distance and tilt. Per set (:func:`summarize`): coverage of
each image, ROS-style X / Y / size / skew ranges, tilt and distance ranges, near-duplicate
poses, usable pairs, and a PASS / WARN / FAIL verdict with advice. On a rig of named
cameras (rig.toml ``[cameras.*]``) every camera is measured and summarized on its own, with
the views each pair shares (:func:`summarize_rig`). Thresholds: :class:`CheckThresholds`,
docs/capture-check.md. Conventions: docs/conventions.md.
"""

from .metrics import (board_pose, board_region_mask, guessed_camera, ros_parameters,
                      sharpness_px, square_levels)
from .run import CheckReport, format_report, load_prior, run_check, watch
from .setlevel import (coverage_grid, heatmap_lines, near_duplicates, quadrant_coverage, ros_progress,
                       shared_views, summarize, summarize_rig)
from .thresholds import CheckThresholds, resolve_thresholds
from .view import ISSUE_TEXT, ViewCheck, check_view

__all__ = ["CheckReport", "CheckThresholds", "ISSUE_TEXT", "ViewCheck", "board_pose",
           "board_region_mask", "check_view", "coverage_grid", "format_report", "guessed_camera",
           "heatmap_lines", "load_prior", "near_duplicates", "quadrant_coverage", "resolve_thresholds",
           "ros_parameters", "ros_progress", "run_check", "shared_views", "sharpness_px", "square_levels",
           "summarize", "summarize_rig", "watch"]
