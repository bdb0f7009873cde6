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

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    # --- forward model: true = f(params, measured) ---------------------------------
    def apply(self, params: np.ndarray, measured_mm: np.ndarray) -> np.ndarray:
        """(N,) true depth, mm, from (N,) measured depth, mm."""
        raise NotImplementedError

    def d_apply(self, params: np.ndarray, measured_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d true / d params (N, P), d true / d measured (N,))."""
        raise NotImplementedError

    # --- inverse ---------------------------------------------------------------------
    def measured_from_true(self, params: np.ndarray, true_mm: np.ndarray, *,
                           iterations: int = 20) -> np.ndarray:
        """(N,) depth the sensor reports for a surface truly at (N,) ``true_mm``."""
        t = np.asarray(true_mm, float)
        m = t.copy()
        for _ in range(iterations):
            f = self.apply(params, m) - t
            _, dm = self.d_apply(params, m)
            step = f / dm
            m = m - step
            if np.all(np.abs(step) < 1e-9 * (1.0 + np.abs(m))):
                break
        return m

    def jacobian_measured_from_true(self, params: np.ndarray, true_mm: np.ndarray
                                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(measured (N,), d measured / d params (N, P), d measured / d true (N,))."""
        m = self.measured_from_true(params, true_mm)
        dp, dm = self.d_apply(params, m)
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

    def apply(self, params, measured_mm):
        s, o = params[0], params[1]
        return s * np.asarray(measured_mm, float) + o

    def d_apply(self, params, measured_mm):
        m = np.asarray(measured_mm, float)
        return np.column_stack([m, np.ones_like(m)]), np.full_like(m, params[0])

    def measured_from_true(self, params, true_mm, *, iterations: int = 20):
        s, o = params[0], params[1]
        return (np.asarray(true_mm, float) - o) / s


class Offset(DepthCorrection):
    """``true = measured + offset_mm`` (a sensor with a trusted scale)."""

    def apply(self, params, measured_mm):
        return np.asarray(measured_mm, float) + params[0]

    def d_apply(self, params, measured_mm):
        m = np.asarray(measured_mm, float)
        return np.ones((len(m), 1)), np.ones_like(m)

    def measured_from_true(self, params, true_mm, *, iterations: int = 20):
        return np.asarray(true_mm, float) - params[0]


class ScaleOffsetQuadratic(DepthCorrection):
    """``true = scale * m + offset_mm + quad * ((m - 1500) / 1000)^2`` with m the measured mm.

    A first step towards the distance-dependent ("wiggling") error of real ToF sensors;
    centred at 1.5 m so ``quad`` (mm) is weakly coupled to the offset.
    """

    centre_mm = 1500.0

    def apply(self, params, measured_mm):
        m = np.asarray(measured_mm, float)
        u = (m - self.centre_mm) / 1000.0
        return params[0] * m + params[1] + params[2] * u * u

    def d_apply(self, params, measured_mm):
        m = np.asarray(measured_mm, float)
        u = (m - self.centre_mm) / 1000.0
        return (np.column_stack([m, np.ones_like(m), u * u]),
                params[0] + 2.0 * params[2] * u / 1000.0)


REGISTRY: dict[str, DepthCorrection] = {
    "scale_offset": ScaleOffset("scale_offset", ("scale", "offset_mm"), (1.0, 0.0)),
    "offset": Offset("offset", ("offset_mm",), (0.0,)),
    "scale_offset_quadratic": ScaleOffsetQuadratic(
        "scale_offset_quadratic", ("scale", "offset_mm", "quad_mm"), (1.0, 0.0, 0.0)),
}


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

    def apply(self, z_measured_mm: np.ndarray) -> np.ndarray:
        """Corrected depth (mm) from measured depth (mm)."""
        return self._model.apply(self.params, np.asarray(z_measured_mm, dtype=float))

    def measured_from_true(self, z_true_mm: np.ndarray) -> np.ndarray:
        """The depth the sensor reports for a surface truly at ``z_true_mm``."""
        return self._model.measured_from_true(self.params, np.asarray(z_true_mm, dtype=float))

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


def max_abs_error(model: DepthCorrection, params: np.ndarray, true_model: DepthCorrection,
                  true_params: np.ndarray, *, lo_mm: float = 500.0, hi_mm: float = 2500.0,
                  n: int = 201) -> float:
    """Worst |difference| (mm) of two corrections' true depth over measured depths lo..hi."""
    if hi_mm <= lo_mm:
        raise InputError(f"depth range must be increasing, got {lo_mm}..{hi_mm} mm")
    m = np.linspace(lo_mm, hi_mm, n)
    return float(np.max(np.abs(model.apply(params, m) - true_model.apply(true_params, m))))
