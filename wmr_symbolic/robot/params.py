"""Physical and design parameters of the WMR (Table 1 of the paper plus λ and L).

Numeric values live here, apart from the symbolic model (:mod:`wmr_symbolic.robot.model`), which is
built with symbolic parameters.  Every CasADi function of the model takes the parameter vector
``p = WMRParams.vector()`` as its last input, in the order of :data:`PARAM_NAMES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from wmr_symbolic.core.checks import check_keys
from wmr_symbolic.core.errors import ParameterError, WMRTypeError
from wmr_symbolic.core.tomlio import load_toml


def _p(default, unit, meaning, rule="positive"):
    return field(default=default, metadata={"unit": unit, "meaning": meaning, "rule": rule})


@dataclass(frozen=True, kw_only=True)
class WMRParams:
    """Parameters of the wheeled mobile robot and of the error model.

    Defaults are Table 1 of the paper; ``lam`` and ``L`` are design constants the paper leaves
    open (see ``derivations/wmr_model.md``).

    Attributes
    ----------
    m_G : float
        Mass of the platform [kg].
    m_w : float
        Mass of each driving wheel [kg].
    I_G : float
        Moment of inertia of the platform about the vertical axis through G [kg m^2].
    I_w : float
        Moment of inertia of each wheel about its spin axis [kg m^2].
    I_D : float
        Moment of inertia of each wheel about a diameter [kg m^2].
    a : float
        Distance from the axle midpoint M to the centre of mass G, ahead of M [m].
    b : float
        Half of the axle length: wheels sit at +-b from M along the axle [m].
    r : float
        Wheel radius [m].
    lam : float
        λ > 0 of the error state x2 = ė_p + λ e_p [1/s].  Default 1.0 s⁻¹ (not in the paper).
    L : float
        Offset >= 0 of the tracked point P = M + L (cos θ, sin θ) ahead of M [m].  Default L = a
        (track the centre of mass G): det κ = -r²(e_p1 + L)/(2b) is then regular on the
        reference.  L = 0 is the paper's literal mode, where κ is singular at e_p1 = 0.
    """

    m_G: float = _p(30.0, "kg", "mass of the platform")
    m_w: float = _p(1.0, "kg", "mass of each wheel")
    I_G: float = _p(15.625, "kg m^2", "inertia of the platform about the vertical axis through G")
    I_w: float = _p(0.1, "kg m^2", "inertia of each wheel about its spin axis")
    I_D: float = _p(0.0025, "kg m^2", "inertia of each wheel about a diameter")
    a: float = _p(0.3, "m", "distance from M (axle midpoint) to G (centre of mass), ahead of M")
    b: float = _p(0.75, "m", "half axle length (wheels at +-b from M)")
    r: float = _p(0.15, "m", "wheel radius")
    lam: float = _p(1.0, "1/s", "lambda of x2 = de_p/dt + lambda e_p (design constant)")
    L: float = _p(0.3, "m", "offset of the tracked point ahead of M (0 = the paper's literal M)",
                  rule="nonnegative")

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise WMRTypeError(f"parameter {f.name}: expected a real number, found "
                                   f"{type(value).__name__} {value!r}")
            if not math.isfinite(value):
                raise ParameterError(f"parameter {f.name}: expected a finite value, found {value!r}")
            rule = f.metadata["rule"]
            if rule == "positive" and not value > 0:
                raise ParameterError(f"parameter {f.name} [{f.metadata['unit']}]: expected a value > 0, "
                                     f"found {value!r}")
            if rule == "nonnegative" and not value >= 0:
                raise ParameterError(f"parameter {f.name} [{f.metadata['unit']}]: expected a value >= 0, "
                                     f"found {value!r}")
            object.__setattr__(self, f.name, float(value))

    # ------------------------------------------------------------------ conversions
    def vector(self) -> np.ndarray:
        """Parameter vector ``p`` (shape (10,)) in the order of :data:`PARAM_NAMES`."""
        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=float)

    def as_dict(self) -> dict:
        return {n: getattr(self, n) for n in PARAM_NAMES}

    def replace(self, **changes) -> "WMRParams":
        """A copy with some fields changed (validated again)."""
        check_keys(changes, PARAM_NAMES, "parameters")
        return replace(self, **changes)

    @classmethod
    def from_mapping(cls, data, *, source: str = "parameters") -> "WMRParams":
        """Build from a mapping of field names to numbers; unknown keys are rejected by name."""
        check_keys(data, PARAM_NAMES, source, what="parameter key")
        return cls(**data)

    @classmethod
    def from_toml(cls, path) -> "WMRParams":
        """Load from a TOML file with top-level keys named as the fields (all optional)."""
        data = load_toml(path, "parameter file")
        return cls.from_mapping(data, source=f"parameter file {str(path)!r}")

    @staticmethod
    def describe() -> list[dict]:
        """Name, default, unit, meaning and rule of every parameter (for documentation)."""
        return [{"name": f.name, "default": f.default, "unit": f.metadata["unit"],
                 "meaning": f.metadata["meaning"], "rule": f.metadata["rule"]}
                for f in fields(WMRParams)]


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(WMRParams))
