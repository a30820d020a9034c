"""Single-precision C from CasADi's generated text: float math functions and float literals.

CasADi 3.8.2's ``CodeGenerator`` has a ``casadi_real`` option (``"float"`` makes the data
float) but no option for the rest: the math calls stay the double functions (``sin``,
``sqrt``, ``fmax`` ... promote their float arguments to double and back) and every numeric
constant is written as a double literal (``1.0000000000000001e-01``).  Its ``real_min``
option only names the ``casadi_real_min`` macro of the QP runtimes, not the constants of an
SX graph.  :func:`single_precision_text` rewrites the generated text:

* every call of a ``<math.h>`` double function of :data:`FLOAT_FUNCTIONS` becomes the float
  function (``sin(`` -> ``sinf(``; an identifier that merely ends in the name, such as
  ``casadi_fmax(``, is left alone);
* every floating literal in code (not in comments or strings) becomes the float literal of its
  nearest float, written with the fewest digits that round-trip (``1.0000000000000001e-01`` ->
  ``1.e-01f``);
* a literal that does not exist in float -- a non-zero value whose nearest float is 0 or
  subnormal, or a finite value that overflows -- is an error, unless ``floors`` names it: a
  floor constant of a double graph (e.g. the smallest normal double) is replaced by the
  single-precision floor the graph's author gives.

What is left for the compiler to find: ``-Wdouble-promotion -Wfloat-conversion
-Wunsuffixed-float-constants -Werror`` (:data:`FLOAT_WARNINGS`) reject any double that
remains.  The module knows nothing about the wheeled mobile robot.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

import numpy as np

from wmr_symbolic.core.errors import WMRInputError, WMRTypeError
from wmr_symbolic.engines.build import CodegenError

__all__ = ["FLOAT_FUNCTIONS", "FLOAT_WARNINGS", "DOUBLE_MATH_FUNCTIONS", "float_literal",
           "single_precision_text"]

#: ``<math.h>`` functions CasADi's C can call, each replaced by its float version (``+ "f"``).
FLOAT_FUNCTIONS = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
                   "asinh", "acosh", "atanh", "exp", "expm1", "log", "log1p", "log10", "sqrt",
                   "cbrt", "pow", "fabs", "fmin", "fmax", "floor", "ceil", "round", "trunc",
                   "fmod", "remainder", "copysign", "erf", "erfc", "hypot", "lgamma", "tgamma")
#: Names of the double math functions (for the ``nm`` check of an object file: none of them
#: may be referenced by single-precision code).
DOUBLE_MATH_FUNCTIONS = FLOAT_FUNCTIONS
#: Warnings (as errors) under which single-precision code must compile: no float promoted to
#: double, no implicit conversion that changes a value, no unsuffixed (double) constant.
FLOAT_WARNINGS = ("-Wdouble-promotion", "-Wfloat-conversion", "-Wunsuffixed-float-constants")

_CALL = re.compile(r"(?<![A-Za-z0-9_])(" + "|".join(FLOAT_FUNCTIONS) + r")(\s*\()")
# a decimal floating literal without suffix: digits with a point and/or an exponent
_LITERAL = re.compile(r"(?<![A-Za-z0-9_.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)"
                      r"(?![A-Za-z0-9_.])")
# comments and string/char literals, which are copied unchanged
_SKIP = re.compile(r"/\*.*?\*/|//[^\n]*|\"(?:\\.|[^\"\\])*\"|'(?:\\.|[^'\\])*'", re.S)
_FLT_MIN = float(np.finfo(np.float32).tiny)
_FLT_MAX = float(np.finfo(np.float32).max)


def float_literal(value: float) -> str:
    """C float literal of the float nearest to ``value``, shortest digits that round-trip.

    Parameters
    ----------
    value : float
        A finite number whose nearest float is 0 or normal.

    Returns
    -------
    str
        E.g. ``"1.e-01f"`` for 0.1, ``"0.f"`` for 0.

    Raises
    ------
    wmr_symbolic.core.errors.WMRInputError
        ``value`` has no float (not finite, overflows, or underflows to 0 or a subnormal).
    """
    v = float(value)
    f = np.float32(v)
    if not math.isfinite(v) or not np.isfinite(f):
        raise WMRInputError(f"value: expected a number that exists in float (|v| <= "
                            f"{_FLT_MAX:g}), found {v!r}")
    if v != 0.0 and abs(float(f)) < _FLT_MIN:
        raise WMRInputError(f"value: expected 0 or a number with a normal float (|v| >= "
                            f"FLT_MIN = {_FLT_MIN:g}), found {v!r}")
    return np.format_float_scientific(f, unique=True, exp_digits=2) + "f"


def _check_floors(floors) -> dict:
    if floors is None:
        return {}
    if not isinstance(floors, Mapping):
        raise WMRTypeError(f"floors: expected a dict of float to float or None, found "
                           f"{type(floors).__name__}")
    out = {}
    for k, v in floors.items():
        try:
            float_literal(v)
        except WMRInputError as exc:
            raise WMRInputError(f"floors[{k!r}]: expected a single-precision floor, {exc}") from exc
        out[float(k)] = float(v)
    return out


def single_precision_text(c_text: str, *, floors=None) -> tuple[str, dict]:
    """Rewrite CasADi's generated C (made with ``casadi_real="float"``) to single precision.

    Parameters
    ----------
    c_text : str
        The generated C file.
    floors : dict of float to float, optional
        Double constants that do not exist in float, each with its single-precision value
        (e.g. ``{2.2250738585072014e-308: 2.0 ** -86}``).  Any other such constant raises.

    Returns
    -------
    (str, dict)
        The text, and what was replaced: ``{"functions": {name: count}, "literals": count,
        "floors": {double literal: float literal}}``.

    Raises
    ------
    wmr_symbolic.engines.build.CodegenError
        A constant that has no float and is not in ``floors``.
    """
    if not isinstance(c_text, str):
        raise WMRTypeError(f"c_text: expected a str, found {type(c_text).__name__}")
    floor_map = _check_floors(floors)
    stats = {"functions": {}, "literals": 0, "floors": {}}

    def literal(m):
        text = m.group(1)
        v = float(text)
        if v in floor_map:
            new = float_literal(floor_map[v])
            stats["floors"][text] = new
            return new
        try:
            new = float_literal(v)
        except WMRInputError as exc:
            raise CodegenError(f"constant {text}: expected a value that exists in single "
                               f"precision (or a floor named in floors), found none: "
                               f"{exc}") from exc
        stats["literals"] += 1
        return new

    def call(m):
        stats["functions"][m.group(1)] = stats["functions"].get(m.group(1), 0) + 1
        return m.group(1) + "f" + m.group(2)

    def code(part: str) -> str:
        return _CALL.sub(call, _LITERAL.sub(literal, part))

    out, pos = [], 0
    for m in _SKIP.finditer(c_text):
        out.append(code(c_text[pos:m.start()]))
        out.append(m.group(0))
        pos = m.end()
    out.append(code(c_text[pos:]))
    return "".join(out), stats
