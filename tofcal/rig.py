"""An RGB + ToF rig: two cameras, the ToF->RGB extrinsics and the ToF depth correction
(tofcal.depth_model.DepthModel, the one depth-correction type).

Frames (docs/conventions.md): ``X_rgb = R_rgb_tof @ X_tof + t_rgb_tof_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .camera import CameraModel
from .errors import InputError
from .depth_model import DepthModel as _DepthModel

# the one depth-correction type (re-exported here, where the rig types live)
DepthModel = _DepthModel


@dataclass(frozen=True)
class Rig:
    """Two cameras and the transform taking ToF-frame points into the RGB frame (mm)."""

    rgb: CameraModel | None
    tof: CameraModel | None
    R_rgb_tof: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_rgb_tof_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    depth_model: DepthModel = field(default_factory=DepthModel)
    depth_kind: str = "z"  # "z" (distance along the optical axis) or "radial"

    def __post_init__(self) -> None:
        R = np.asarray(self.R_rgb_tof, dtype=float).reshape(3, 3)
        t = np.asarray(self.t_rgb_tof_mm, dtype=float).reshape(3)
        object.__setattr__(self, "R_rgb_tof", R)
        object.__setattr__(self, "t_rgb_tof_mm", t)
        if self.depth_kind not in ("z", "radial"):
            raise InputError(f"depth kind must be 'z' or 'radial', got {self.depth_kind!r}")

    def rgb_from_tof(self, points_tof_mm: np.ndarray) -> np.ndarray:
        """(N, 3) ToF-frame points -> (N, 3) RGB-frame points, mm."""
        return np.asarray(points_tof_mm) @ self.R_rgb_tof.T + self.t_rgb_tof_mm

    def tof_from_rgb(self, points_rgb_mm: np.ndarray) -> np.ndarray:
        return (np.asarray(points_rgb_mm) - self.t_rgb_tof_mm) @ self.R_rgb_tof

    def to_dict(self) -> dict[str, Any]:
        return {
            "cameras": {k: c.to_dict() for k, c in (("rgb", self.rgb), ("tof", self.tof)) if c},
            "extrinsics": {"tof_to_rgb": {"R": self.R_rgb_tof.tolist(),
                                          "t_mm": self.t_rgb_tof_mm.tolist()}},
            "depth_model": self.depth_model.to_dict(),
            "depth_kind": self.depth_kind,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Rig":
        cams = d.get("cameras", {})
        ext = d.get("extrinsics", {}).get("tof_to_rgb", {})
        return cls(
            rgb=CameraModel.from_dict(cams["rgb"], name="rgb") if "rgb" in cams else None,
            tof=CameraModel.from_dict(cams["tof"], name="tof") if "tof" in cams else None,
            R_rgb_tof=np.asarray(ext.get("R", np.eye(3)), float),
            t_rgb_tof_mm=np.asarray(ext.get("t_mm", np.zeros(3)), float),
            depth_model=DepthModel.from_dict(d.get("depth_model", {})),
            depth_kind=d.get("depth_kind", "z"),
        )
