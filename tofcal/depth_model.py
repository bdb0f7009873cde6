"""ToF depth correction models: a small registry the joint solve can optimize.

A model maps the depth the sensor *reports* (``measured``) to the true depth
(``true = apply(params, measured)``), in mm, of the kind the sensor reports (z or radial,
docs/conventions.md). The joint solve needs the inverse, the depth the sensor should report
for a surface truly at ``true`` (``measured_from_true``), and its derivatives with respect to
the parameters and to ``true``: the depth residual is ``measured - measured_from_true(true)``
(CALIBRATION-NOTES: unbiased, unlike the point-to-plane distance of the corrected point).

Every model gives the forward map and its derivatives; the inverse defaults to Newton
iterations on the forward map and its Jacobian follows from the implicit function theorem,
so adding a model means writing ``apply`` and ``d_apply`` only.

Some models depend on more than the depth (issue 16): on the **pixel position** of the
sample in the ToF image (``pix_n``, :func:`normalized_pixel`: the raw, distorted pixel
scaled to -1..1 over the image; a term fixed to the sensor's pixel grid, so it does not move
with the intrinsics the joint solve estimates, and register / fuse / validate only need the
pixel grid) or on the **measured distance** beyond a line (a wiggle). Every call takes
``pix_n`` (and ``amplitude``) as keyword arguments; models without such terms ignore them,
models with them raise InputError when they are missing (``needs_pixel``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class DepthCorrection:
    """A depth correction model (stateless; the parameters are passed in).

    name : registry key (also the results file's ``depth_model.kind``).
    param_names : names of the parameters, in order.
    identity : parameters of the identity correction (the starting point of a solve).
    """

    name: str
    param_names: tuple[str, ...]
    identity: tuple[float, ...]

    needs_pixel = False  # the correction depends on the pixel position (pix_n)
    formula = ""  # the correction in one line (the report's depth table)

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def _pixel(self, pix_n: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
        """``pix_n`` as an array of shape ``shape + (2,)``; InputError when missing or mis-shaped."""
        if pix_n is None:
            raise InputError(f"depth model {self.name} needs the pixel position of each depth sample")
        p = np.asarray(pix_n, float)
        if p.shape != tuple(shape) + (2,):
            raise InputError(f"depth model {self.name}: pixel positions {p.shape} for depths {tuple(shape)}")
        return p

    # --- forward model: true = f(params, measured) ---------------------------------
    def apply(self, params: np.ndarray, measured_mm: np.ndarray, *, pix_n: np.ndarray | None = None,
              amplitude: np.ndarray | None = None) -> np.ndarray:
        """True depth, mm, from measured depth, mm (any shape; ``pix_n`` that shape + (2,))."""
        raise NotImplementedError

    def d_apply(self, params: np.ndarray, measured_mm: np.ndarray, *, pix_n: np.ndarray | None = None,
                amplitude: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(d true / d params (N, P), d true / d measured (N,)) for (N,) samples."""
        raise NotImplementedError

    # --- inverse ---------------------------------------------------------------------
    def measured_from_true(self, params: np.ndarray, true_mm: np.ndarray, *,
                           pix_n: np.ndarray | None = None, amplitude: np.ndarray | None = None,
                           iterations: int = 20) -> np.ndarray:
        """Depth the sensor reports for a surface truly at ``true_mm`` (any shape)."""
        t = np.asarray(true_mm, float)
        shape = t.shape
        t = t.ravel()
        pn = None if pix_n is None else np.asarray(pix_n, float).reshape(-1, 2)
        am = None if amplitude is None else np.asarray(amplitude, float).ravel()
        m = t.copy()
        for _ in range(iterations):
            f = self.apply(params, m, pix_n=pn, amplitude=am) - t
            _, dm = self.d_apply(params, m, pix_n=pn, amplitude=am)
            step = f / dm
            m = m - step
            if np.all(np.abs(step[np.isfinite(step)]) < 1e-9 * (1.0 + np.abs(m[np.isfinite(step)]))):
                break
        return m.reshape(shape)

    def jacobian_measured_from_true(self, params: np.ndarray, true_mm: np.ndarray, *,
                                    pix_n: np.ndarray | None = None, amplitude: np.ndarray | None = None
                                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(measured (N,), d measured / d params (N, P), d measured / d true (N,))."""
        m = self.measured_from_true(params, true_mm, pix_n=pix_n, amplitude=amplitude)
        dp, dm = self.d_apply(params, m, pix_n=pix_n, amplitude=amplitude)
        return m, -dp / dm[:, None], 1.0 / dm

    # --- results file --------------------------------------------------------------
    def to_dict(self, params: np.ndarray, std: np.ndarray | None = None) -> dict:
        d: dict = {"kind": self.name}
        for n, v in zip(self.param_names, params):
            d[n] = float(v)
        if std is not None:
            d["std"] = {n: float(s) for n, s in zip(self.param_names, std)}
        return d

    def params_from_dict(self, d: dict) -> np.ndarray:
        return np.array([float(d.get(n, v)) for n, v in zip(self.param_names, self.identity)])


class ScaleOffset(DepthCorrection):
    """``true = scale * measured + offset_mm``."""

    formula = "z = scale * z_measured + offset_mm"

    def apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        s, o = params[0], params[1]
        return s * np.asarray(measured_mm, float) + o

    def d_apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        return np.column_stack([m, np.ones_like(m)]), np.full_like(m, params[0])

    def measured_from_true(self, params, true_mm, *, pix_n=None, amplitude=None, iterations: int = 20):
        s, o = params[0], params[1]
        return (np.asarray(true_mm, float) - o) / s


class Offset(DepthCorrection):
    """``true = measured + offset_mm`` (a sensor with a trusted scale)."""

    formula = "z = z_measured + offset_mm"

    def apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        return np.asarray(measured_mm, float) + params[0]

    def d_apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        return np.ones((len(m), 1)), np.ones_like(m)

    def measured_from_true(self, params, true_mm, *, pix_n=None, amplitude=None, iterations: int = 20):
        return np.asarray(true_mm, float) - params[0]


class ScaleOffsetQuadratic(DepthCorrection):
    """``true = scale * m + offset_mm + quad * ((m - 1500) / 1000)^2`` with m the measured mm.

    A first step towards the distance-dependent ("wiggling") error of real ToF sensors;
    centred at 1.5 m so ``quad`` (mm) is weakly coupled to the offset.
    """

    centre_mm = 1500.0
    formula = "z = scale * m + offset_mm + quad_mm * ((m - 1500) / 1000)^2, m = z_measured"

    def apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        u = (m - self.centre_mm) / 1000.0
        return params[0] * m + params[1] + params[2] * u * u

    def d_apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        u = (m - self.centre_mm) / 1000.0
        return (np.column_stack([m, np.ones_like(m), u * u]),
                params[0] + 2.0 * params[2] * u / 1000.0)


class ScaleOffsetPixel(DepthCorrection):
    """``true = scale * m + offset_mm + c_x x + c_y y + c_xx x^2 + c_xy x y + c_yy y^2`` (mm),
    with (x, y) = ``pix_n`` the sample's pixel scaled to -1..1 over the ToF image
    (:func:`normalized_pixel`).

    The pixel-position error of a real ToF sensor (illumination and sensor-plane timing
    differences, the Kinect v2's ~25 mm across the image) as a quadratic surface over the
    image: fixed to the pixel grid (the raw pixel, not the undistorted ray, so it does not
    trade against the intrinsics the joint solve moves); 5 terms, well determined by a few
    hundred samples per view spread over boards at different places in the image.
    """

    needs_pixel = True
    formula = ("z = scale * m + offset_mm + pixel_x_mm x + pixel_y_mm y + pixel_xx_mm x^2 + pixel_xy_mm x y + "
               "pixel_yy_mm y^2, m = z_measured, (x, y) the pixel scaled to -1..1 over the image")

    def _terms(self, pix_n, shape) -> np.ndarray:
        p = self._pixel(pix_n, shape)
        x, y = p[..., 0], p[..., 1]
        return np.stack([x, y, x * x, x * y, y * y], axis=-1)

    def apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        return params[0] * m + params[1] + self._terms(pix_n, m.shape) @ np.asarray(params[2:7], float)

    def d_apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        return (np.column_stack([m, np.ones_like(m), self._terms(pix_n, m.shape)]),
                np.full_like(m, params[0]))

    def measured_from_true(self, params, true_mm, *, pix_n=None, amplitude=None, iterations: int = 20):
        t = np.asarray(true_mm, float)
        return (t - params[1] - self._terms(pix_n, t.shape) @ np.asarray(params[2:7], float)) / params[0]


class ScalePixelOffset(ScaleOffsetPixel):
    """``true = m * (scale + (c_x x + c_y y + c_xx x^2 + c_xy x y + c_yy y^2) / 1000) + offset_mm``
    with m the measured mm and (x, y) = ``pix_n``: the pixel-position error *proportional* to
    the distance (mm per m), as a sensor that converts its phase to depth with per-pixel
    factors of its own (a z-conversion table from another camera model) makes it."""

    formula = ("z = m * (scale + (pixel_x x + pixel_y y + pixel_xx x^2 + pixel_xy x y + pixel_yy y^2) / 1000) + "
               "offset_mm, m = z_measured, (x, y) the pixel scaled to -1..1, pixel_* in mm per m")

    def apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        g = params[0] + self._terms(pix_n, m.shape) @ np.asarray(params[2:7], float) / 1000.0
        return g * m + params[1]

    def d_apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        T = self._terms(pix_n, m.shape)
        g = params[0] + T @ np.asarray(params[2:7], float) / 1000.0
        return np.column_stack([m, np.ones_like(m), T * (m / 1000.0)[:, None]]), g

    def measured_from_true(self, params, true_mm, *, pix_n=None, amplitude=None, iterations: int = 20):
        t = np.asarray(true_mm, float)
        g = params[0] + self._terms(pix_n, t.shape) @ np.asarray(params[2:7], float) / 1000.0
        return (t - params[1]) / g


#: The wiggle's period (mm of measured distance): a four-bucket ToF sensor with a square-ish
#: modulation aliases its 3rd and 5th harmonics into an error in 4 x the phase, a period of
#: c / (8 f) in distance; f = 80 MHz (the Kinect v2's middle frequency): 468.4 mm.
WIGGLE_MODULATION_MHZ = 80.0
WIGGLE_PERIOD_MM = 299_792_458.0e3 / (8.0 * WIGGLE_MODULATION_MHZ * 1e6)


class _Wiggle:
    """The wiggle term shared by the wiggle models: ``a sin(2 pi m / P) + b cos(2 pi m / P)``
    with m the measured distance and P = :data:`WIGGLE_PERIOD_MM` fixed; the amplitudes (a, b)
    are the model's last two parameters; ``period_mm`` written to and checked in results files."""

    period_mm = WIGGLE_PERIOD_MM

    def _wiggle(self, ab, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(the term, its (N, 2) derivative by (a, b), its derivative by m) at measured ``m``."""
        ph = 2.0 * np.pi * m / self.period_mm
        s, c = np.sin(ph), np.cos(ph)
        k = 2.0 * np.pi / self.period_mm
        return ab[0] * s + ab[1] * c, np.column_stack([s, c]), k * (ab[0] * c - ab[1] * s)

    def to_dict(self, params, std=None):
        return {**DepthCorrection.to_dict(self, params, std), "period_mm": float(self.period_mm)}

    def params_from_dict(self, d):
        p = self.period_mm
        if "period_mm" in d and abs(float(d["period_mm"]) - p) > 1e-6 * p:
            raise InputError(f"depth model {self.name}: period_mm {d['period_mm']} is not the {p:.1f} mm tofcal's "
                             "wiggle uses")
        return DepthCorrection.params_from_dict(self, d)


class ScaleOffsetWiggle(_Wiggle, DepthCorrection):
    """``true = scale * m + offset_mm + a_mm sin(2 pi m / P) + b_mm cos(2 pi m / P)`` with m the
    measured distance and P = :data:`WIGGLE_PERIOD_MM` fixed (the distance-dependent
    "wiggling" of four-bucket ToF: a sinusoid, linear in its two amplitudes, with the period
    the modulation frequency sets, rather than a spline whose knots the few board distances of
    a calibration set cannot place)."""

    formula = (f"z = scale * m + offset_mm + wiggle_sin_mm sin(2 pi m / P) + wiggle_cos_mm cos(2 pi m / P), "
               f"m = z_measured, P = {WIGGLE_PERIOD_MM:.1f} mm")

    def apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        return params[0] * m + params[1] + self._wiggle(params[2:4], m)[0]

    def d_apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        _, dab, dm = self._wiggle(params[2:4], m)
        return np.column_stack([m, np.ones_like(m), dab]), params[0] + dm


class ScalePixelOffsetWiggle(_Wiggle, ScalePixelOffset):
    """:class:`ScalePixelOffset` plus the wiggle of :class:`ScaleOffsetWiggle`:
    ``true = m * (scale + pixel terms / 1000) + offset_mm + a sin(2 pi m / P) + b cos(2 pi m / P)``
    (both a pixel-position and a distance error, 9 parameters)."""

    formula = ("z = m * (scale + (pixel_x x + ... + pixel_yy y^2) / 1000) + offset_mm + wiggle_sin_mm sin(2 pi m / P) "
               f"+ wiggle_cos_mm cos(2 pi m / P), m = z_measured, (x, y) the pixel scaled to -1..1, P = "
               f"{WIGGLE_PERIOD_MM:.1f} mm")

    def apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        return ScalePixelOffset.apply(self, params, m, pix_n=pix_n) + self._wiggle(params[7:9], m)[0]

    def d_apply(self, params, measured_mm, *, pix_n=None, amplitude=None):
        m = np.asarray(measured_mm, float)
        dp, dm = ScalePixelOffset.d_apply(self, params, m, pix_n=pix_n)
        _, dab, dmw = self._wiggle(params[7:9], m)
        return np.column_stack([dp, dab]), dm + dmw

    def measured_from_true(self, params, true_mm, *, pix_n=None, amplitude=None, iterations: int = 20):
        # no closed form with the wiggle: the Newton iterations of the base class
        return DepthCorrection.measured_from_true(self, params, true_mm, pix_n=pix_n, iterations=iterations)


REGISTRY: dict[str, DepthCorrection] = {
    "scale_offset": ScaleOffset("scale_offset", ("scale", "offset_mm"), (1.0, 0.0)),
    "offset": Offset("offset", ("offset_mm",), (0.0,)),
    "scale_offset_quadratic": ScaleOffsetQuadratic(
        "scale_offset_quadratic", ("scale", "offset_mm", "quad_mm"), (1.0, 0.0, 0.0)),
    "scale_offset_wiggle": ScaleOffsetWiggle(
        "scale_offset_wiggle", ("scale", "offset_mm", "wiggle_sin_mm", "wiggle_cos_mm"), (1.0, 0.0, 0.0, 0.0)),
    "scale_offset_pixel": ScaleOffsetPixel(
        "scale_offset_pixel", ("scale", "offset_mm", "pixel_x_mm", "pixel_y_mm", "pixel_xx_mm", "pixel_xy_mm",
                               "pixel_yy_mm"), (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
    "scale_pixel_offset": ScalePixelOffset(
        "scale_pixel_offset", ("scale", "offset_mm", "pixel_x_mm_per_m", "pixel_y_mm_per_m", "pixel_xx_mm_per_m",
                               "pixel_xy_mm_per_m", "pixel_yy_mm_per_m"), (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
    "scale_pixel_offset_wiggle": ScalePixelOffsetWiggle(
        "scale_pixel_offset_wiggle", ("scale", "offset_mm", "pixel_x_mm_per_m", "pixel_y_mm_per_m", "pixel_xx_mm_per_m",
                                      "pixel_xy_mm_per_m", "pixel_yy_mm_per_m", "wiggle_sin_mm", "wiggle_cos_mm"),
        (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
}


def normalized_pixel(pixel_px: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Pixel positions (..., 2) (u, v), px (OpenCV centres, docs/conventions.md) scaled to
    -1..1 over an image of ``image_size`` (w, h): ``x = (2 u + 1 - w) / w``, the same for y
    (the image's outer edges at -1 and 1): the ``pix_n`` of the pixel-position depth models."""
    p = np.asarray(pixel_px, float)
    w, h = float(image_size[0]), float(image_size[1])
    return np.stack([(2.0 * p[..., 0] + 1.0 - w) / w, (2.0 * p[..., 1] + 1.0 - h) / h], axis=-1)


def normalized_pixel_grid(image_size: tuple[int, int]) -> np.ndarray:
    """(h, w, 2) ``pix_n`` of every pixel of an image of ``image_size`` (w, h)
    (:func:`tofcal.geometry.pixel_grid`, scaled by :func:`normalized_pixel`)."""
    from .geometry import pixel_grid

    w, h = int(image_size[0]), int(image_size[1])
    return normalized_pixel(pixel_grid(w, h), (w, h)).reshape(h, w, 2)


#: keys of a results file's ``depth_model`` block that are not parameters of the correction
DEPTH_MODEL_META_KEYS = frozenset({"kind", "std", "valid_range_mm", "estimated", "period_mm"})


def depth_param_names(dm: dict) -> list[str]:
    """The parameter names of a results file's ``depth_model`` block ``dm``, in its order: the
    keys with a number, less :data:`DEPTH_MODEL_META_KEYS` (``period_mm`` is a constant)."""
    return [k for k, v in dm.items() if k not in DEPTH_MODEL_META_KEYS
            and isinstance(v, (int, float)) and not isinstance(v, bool)]


def get_model(name: str) -> DepthCorrection:
    """The registered depth correction model ``name``; InputError lists the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise InputError(f"unknown depth model {name!r}; known: {', '.join(REGISTRY)}") from None


class DepthModel:
    """A ToF depth correction with its parameters: the one depth-correction type of tofcal
    (the rig, the results file, the report and the synthetic truth all use it).

    ``DepthModel(scale, offset_mm)`` is the default ``scale_offset`` model; any registered
    model by ``kind`` with ``params`` in its order (``DepthModel(kind="offset",
    params=(5.0,))``), or with named parameters left at the identity. Immutable; equal
    when kind and parameters are.
    """

    __slots__ = ("_model", "_params")

    def __init__(self, scale: float | None = None, offset_mm: float | None = None, *,
                 kind: str = "scale_offset", params: tuple[float, ...] | np.ndarray | None = None):
        model = get_model(kind)
        if params is None:
            named = dict(zip(model.param_names, model.identity))
            for name, value in (("scale", scale), ("offset_mm", offset_mm)):
                if value is None:
                    continue
                if name not in named:
                    raise InputError(f"depth model {kind} has no parameter {name!r}")
                named[name] = float(value)
            params = tuple(named[n] for n in model.param_names)
        p = tuple(float(x) for x in np.ravel(params))
        if len(p) != model.n_params:
            raise InputError(f"depth model {kind} takes {model.n_params} parameters, got {len(p)}")
        object.__setattr__(self, "_model", model)
        object.__setattr__(self, "_params", p)

    def __setattr__(self, name, value):
        raise AttributeError("DepthModel is immutable")

    @property
    def kind(self) -> str:
        return self._model.name

    @property
    def correction(self) -> DepthCorrection:
        return self._model

    @property
    def params(self) -> np.ndarray:
        return np.array(self._params, float)

    @property
    def scale(self) -> float:
        return dict(zip(self._model.param_names, self._params)).get("scale", 1.0)

    @property
    def offset_mm(self) -> float:
        return dict(zip(self._model.param_names, self._params)).get("offset_mm", 0.0)

    @property
    def needs_pixel(self) -> bool:
        """The correction depends on the pixel position: pass ``pix_n`` (:func:`normalized_pixel`)."""
        return self._model.needs_pixel

    def apply(self, z_measured_mm: np.ndarray, *, pix_n: np.ndarray | None = None,
              amplitude: np.ndarray | None = None) -> np.ndarray:
        """Corrected depth (mm) from measured depth (mm), any shape; ``pix_n`` that shape + (2,)
        (:func:`normalized_pixel` / :func:`normalized_pixel_grid`), needed when :attr:`needs_pixel`."""
        return self._model.apply(self.params, np.asarray(z_measured_mm, dtype=float), pix_n=pix_n,
                                 amplitude=amplitude)

    def measured_from_true(self, z_true_mm: np.ndarray, *, pix_n: np.ndarray | None = None,
                           amplitude: np.ndarray | None = None) -> np.ndarray:
        """The depth the sensor reports for a surface truly at ``z_true_mm`` (as :meth:`apply`)."""
        return self._model.measured_from_true(self.params, np.asarray(z_true_mm, dtype=float), pix_n=pix_n,
                                              amplitude=amplitude)

    def _grid(self, shape: tuple[int, ...]) -> np.ndarray | None:
        if len(shape) != 2:
            raise InputError(f"depth model {self.kind}: a depth image must be (h, w), got shape {shape}")
        return normalized_pixel_grid((shape[1], shape[0])) if self.needs_pixel else None

    def apply_image(self, z_measured_mm: np.ndarray) -> np.ndarray:
        """Corrected depth (mm) of a whole (h, w) depth image (its pixel grid as ``pix_n``)."""
        z = np.asarray(z_measured_mm, dtype=float)
        return self.apply(z, pix_n=self._grid(z.shape))

    def measured_from_true_image(self, z_true_mm: np.ndarray) -> np.ndarray:
        """The (h, w) depth image the sensor reports for true depths ``z_true_mm`` (h, w)."""
        z = np.asarray(z_true_mm, dtype=float)
        return self.measured_from_true(z, pix_n=self._grid(z.shape))

    def to_dict(self) -> dict:
        return self._model.to_dict(self.params)

    @classmethod
    def from_dict(cls, d: dict) -> "DepthModel":
        m = get_model(d.get("kind", "scale_offset"))
        return cls(kind=m.name, params=m.params_from_dict(d))

    def __eq__(self, other) -> bool:
        return isinstance(other, DepthModel) and self.kind == other.kind and self._params == other._params

    def __hash__(self) -> int:
        return hash((self.kind, self._params))

    def __repr__(self) -> str:
        return f"DepthModel(kind={self.kind!r}, " + ", ".join(
            f"{n}={v:g}" for n, v in zip(self._model.param_names, self._params)) + ")"


def over_the_image(depth_mm: np.ndarray, needs_pixel: bool, *, pixel_steps: int = 9
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """(depths, pix_n) to compare corrections over: ``depth_mm`` (N,) as it is with no pixel
    positions, or, when a correction ``needs_pixel``, every depth at each position of a
    ``pixel_steps`` square grid spanning the image (-1..1): (N * steps^2,) and (N * steps^2, 2)."""
    if not needs_pixel:
        return depth_mm, None
    g = np.linspace(-1.0, 1.0, pixel_steps)
    pn = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    return np.repeat(depth_mm, len(pn)), np.tile(pn, (len(depth_mm), 1))


def max_abs_error(model: DepthCorrection, params: np.ndarray, true_model: DepthCorrection,
                  true_params: np.ndarray, *, lo_mm: float = 500.0, hi_mm: float = 2500.0,
                  n: int = 201, pixel_steps: int = 9) -> float:
    """Worst |difference| (mm) of two corrections' true depth over measured depths lo..hi
    and, when either depends on the pixel position, over a ``pixel_steps`` square grid of
    pixel positions spanning the image (-1..1)."""
    if hi_mm <= lo_mm:
        raise InputError(f"depth range must be increasing, got {lo_mm}..{hi_mm} mm")
    m, pn = over_the_image(np.linspace(lo_mm, hi_mm, n), model.needs_pixel or true_model.needs_pixel,
                           pixel_steps=pixel_steps)
    return float(np.max(np.abs(model.apply(params, m, pix_n=pn) - true_model.apply(true_params, m, pix_n=pn))))
