"""Camera model: pinhole intrinsics plus a lens model's distortion.

Conventions (docs/conventions.md): image size is (width, height); pixel (0, 0) is the
centre of the top-left pixel (OpenCV); distortion is in OpenCV order
(k1, k2, p1, p2, k3[, k4, k5, k6]) for ``opencv5`` / ``opencv8``, and (k1, k2, k3, k4) of
cv2.fisheye's equidistant model for ``fisheye``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .errors import InputError

#: lens model -> number of distortion coefficients (docs/conventions.md, "Lens model")
LENS_MODELS = {"opencv5": 5, "opencv8": 8, "fisheye": 4}
#: lens model -> the names of its distortion coefficients, in order
DIST_NAMES = {"opencv5": ("k1", "k2", "p1", "p2", "k3"),
              "opencv8": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
              "fisheye": ("k1", "k2", "k3", "k4")}


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera.

    image_size : (width, height) in px.
    fx, fy, cx, cy : px, OpenCV pixel-centre convention.
    dist : distortion coefficients, ``DIST_NAMES[lens_model]``: 5 for ``opencv5``, 8 for
        ``opencv8`` (OpenCV order), 4 for ``fisheye`` (cv2.fisheye's k1 k2 k3 k4).
    """

    image_size: tuple[int, int]
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    lens_model: str = "opencv5"
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if self.lens_model not in LENS_MODELS:
            raise InputError(
                f"unknown lens model {self.lens_model!r}; known: {', '.join(LENS_MODELS)}"
            )
        n = LENS_MODELS[self.lens_model]
        dist = tuple(float(d) for d in self.dist)
        if len(dist) < n:
            dist = dist + (0.0,) * (n - len(dist))
        if len(dist) != n:
            raise InputError(
                f"lens model {self.lens_model} takes {n} distortion coefficients, got {len(dist)}"
            )
        object.__setattr__(self, "dist", dist)
        w, h = self.image_size
        object.__setattr__(self, "image_size", (int(w), int(h)))
        for k in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, k, float(getattr(self, k)))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        """(n,) float distortion coefficients, in ``DIST_NAMES[lens_model]`` order."""
        return np.asarray(self.dist, dtype=float)

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @classmethod
    def from_K(
        cls,
        K: Any,
        dist: Any = (0, 0, 0, 0, 0),
        image_size: tuple[int, int] = (0, 0),
        lens_model: str | None = None,
        name: str = "",
    ) -> "CameraModel":
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise InputError(f"K must be 3x3, got shape {K.shape}")
        d = [float(x) for x in np.ravel(dist)]
        if lens_model is None:  # OpenCV has no 4-coefficient model here: fisheye is never guessed
            lens_model = "opencv8" if len(d) > 5 else "opencv5"
        return cls(
            image_size=tuple(image_size),
            fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2],
            dist=tuple(d), lens_model=lens_model, name=name,
        )

    def with_(self, **changes: Any) -> "CameraModel":
        return replace(self, **changes)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project (N, 3) points in this camera's frame (mm) to (N, 2) px (tofcal.projection)."""
        from .projection import project

        p = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        intr = np.array([self.fx, self.fy, self.cx, self.cy, *self.dist], float)
        return project(p, intr, jac=False, lens_model="fisheye" if self.lens_model == "fisheye" else "opencv")[0]

    def to_dict(self) -> dict[str, Any]:
        return {
            "image_size": list(self.image_size),
            "lens_model": self.lens_model,
            "K": self.K.tolist(),
            "dist": list(self.dist),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, name: str = "") -> "CameraModel":
        try:
            return cls.from_K(
                d["K"], d.get("dist", [0, 0, 0, 0, 0]), tuple(d["image_size"]),
                d.get("lens_model"), name=name,
            )
        except KeyError as e:
            raise InputError(f"camera {name or '?'}: missing field {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:  # a hand-edited file: K not 3x3, dist not numbers, ...
            raise InputError(f"camera {name or '?'}: malformed K, dist or image_size "
                             f"({str(e)[:80]})") from None
