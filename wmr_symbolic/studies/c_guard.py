"""The guarded controller entry point: its status codes and settings, a Python reference, C tests.

``wmr_guard.c`` (written by :func:`wmr_symbolic.studies.c_folder.guard_source`) holds for each
controller configuration ``<prefix>`` (``wmr_``, and ``wmr_learned_`` with a ``learned``
variant) a function ``int <prefix>controller_guarded(...)`` that checks its inputs, calls the
generated ``<prefix>controller_update`` with stack work arrays, checks det κ and the results,
and only then writes the torque and the next state.  This module holds what that C code is
built from and tested against:

* :data:`GUARD_STATUS`, the status codes it returns, and :class:`GuardSettings` /
  :func:`guard_settings`, its constants (the torque bound and the κ margins of a
  configuration, macros in ``wmr_guard.h``);
* :func:`guard_signature`, its C parameter list derived from ``<prefix>controller_update``;
* :func:`guarded_reference`, the same checks in Python with the in-memory function;
* :func:`build_guard_driver` and :func:`run_guard_cases`, a C program that calls it on cases
  read from stdin (optionally under the sanitizers) and the parser of what it prints.

What the guard costs over the plain controller step (``wmr bench``:
:func:`wmr_symbolic.studies.bench_c.bench_codegen` times the step, the update and the guarded
entry point in one run) is the update itself (the saturation, the observer rate of the applied
torque, the Euler step and det κ) and the finiteness checks of some 30 inputs and 16 results.
Measured on x86-64 (gcc -O2), the checks cost about what their instructions cost (a branch per
value, a test of the exponent bits or vectorised multiply-adds were no cheaper than the plain
sum, and breaking the dependency between samples through W changed nothing), so they do the
least work per value: they add the values (one load and one add each; a NaN or an infinity
makes the sum non-finite), test the sum once, and look at the values one by one only when the
sum is not finite (a non-finite value, or finite values whose sum overflows).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import ShapeError, WMRInputError, WMRTypeError
from wmr_symbolic.engines import codegen, cverify
from wmr_symbolic.studies.c_export import BASENAME, PREFIX, export_config

__all__ = ["GUARD_BASENAME", "GUARD_STATUS", "GuardSettings", "guard_settings",
           "guard_signature", "guarded_reference", "build_guard_driver", "run_guard_cases"]

#: Base name of the guarded entry points (``wmr_guard.c``, ``wmr_guard.h``).
GUARD_BASENAME = "wmr_guard"
#: Status codes of the guarded entry point ``<prefix>controller_guarded`` (C macro, value,
#: meaning).  Codes >= 2 reject the sample: the torque is the safe torque 0 and the controller
#: state (W, eta) is left unchanged.
GUARD_STATUS = (
    ("WMR_GUARD_OK", 0, "torque applied as computed; W, eta advanced by dt"),
    ("WMR_GUARD_SATURATED", 1, "torque clipped to +-torque_bound (an entry exceeded it); W, eta "
                               "advanced by dt with the observer fed the clipped torque"),
    ("WMR_GUARD_NONFINITE_INPUT", 2, "NaN or +-Inf in meas, ref, W, eta, t or dt; tau = 0, state "
                                     "unchanged"),
    ("WMR_GUARD_SINGULAR_KAPPA", 3, "abs(det kappa) < det_kappa_margin (e_p1 + L near 0); "
                                    "tau = 0, state unchanged"),
    ("WMR_GUARD_NONFINITE_OUTPUT", 4, "the computed torque or next state is not finite; tau = 0, "
                                      "state unchanged"),
    ("WMR_GUARD_BAD_ARGUMENT", 5, "a null pointer or dt < 0; tau = 0 (if tau is not null), state "
                                  "unchanged"),
    ("WMR_GUARD_EVAL_FAILED", 6, "the generated function returned an error (does not happen for "
                                 "the stateless code generated here); tau = 0, state unchanged"),
)


@dataclass(frozen=True, kw_only=True)
class GuardSettings:
    """The constants of a guarded entry point, generated into ``wmr_guard.h``.

    Parameters
    ----------
    tau_bound : float
        Saturation bound of each wheel torque [N m] (``controller.torque_bound``).
    kappa_margin : float
        Margin on ``|e_p1 + L|`` [m] (``controller.kappa_margin``).
    det_kappa_margin : float
        Margin on ``|det κ|`` [m²/rad²; κ maps wheel speeds to error rates] below which a
        sample is rejected: ``r² · kappa_margin / (2 b)`` with the nominal ``r``, ``b``, since
        ``det κ = −r² (e_p1 + L) / (2 b)``.
    """

    tau_bound: float
    kappa_margin: float
    det_kappa_margin: float

    def __post_init__(self):
        for name in ("tau_bound", "kappa_margin", "det_kappa_margin"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, positive=True))


def guard_settings(config) -> GuardSettings:
    """:class:`GuardSettings` of a scenario: its torque bound and κ margin, nothing else.

    Parameters
    ----------
    config : wmr_symbolic.robot.scenarios.ScenarioConfig

    Returns
    -------
    GuardSettings
    """
    cfg = export_config(config)
    c, p = cfg.controller, cfg.params
    return GuardSettings(tau_bound=c.torque_bound, kappa_margin=c.kappa_margin,
                         det_kappa_margin=p.r ** 2 * c.kappa_margin / (2.0 * p.b))


def guard_signature(update, prefix: str) -> tuple:
    """C parameter list of ``<prefix>controller_guarded`` and the roles of its arguments.

    Parameters
    ----------
    update : casadi.Function
        ``<prefix>controller_update``: inputs ``(..., dt, tau_bound)``, outputs ``(tau, ...,
        tau_raw, det_kappa)``.
    prefix : str
        Prefix of the configuration (for the error message).

    Returns
    -------
    (str, list, list)
        ``(params, inputs, states)``: ``params`` the C parameter text, ``inputs`` the controller
        inputs ``(name, nnz, kind)`` with kind ``"state"`` (in/out pointer), ``"scalar"`` (by
        value) or ``"vector"`` (const pointer), ``states`` the state names.
    """
    names = list(update.name_in())
    if names[-2:] != ["dt", "tau_bound"] or list(update.name_out())[0] != "tau" or list(
            update.name_out())[-2:] != ["tau_raw", "det_kappa"]:
        raise codegen.CodegenError(f"{prefix}controller_update: expected inputs (..., dt, "
                                   f"tau_bound) and outputs (tau, ..., tau_raw, det_kappa), found "
                                   f"{names} -> {list(update.name_out())}")
    states = [n[:-5] for n in update.name_out() if n.endswith("_next")]
    inputs, params = [], []
    for i, n in enumerate(names[:-2]):
        nnz = int(update.nnz_in(i))
        kind = "state" if n in states else ("scalar" if nnz == 1 else "vector")
        inputs.append((n, nnz, kind))
        params.append({"state": "casadi_real* ", "scalar": "casadi_real ",
                       "vector": "const casadi_real* "}[kind] + n)
    params += ["casadi_real dt", "casadi_real* tau"]
    return ", ".join(params), inputs, states


def guarded_reference(update, *, inputs, dt, settings) -> dict:
    """Python reference of the guarded C entry point ``<prefix>controller_guarded``.

    The same checks in the same order as the C code (``wmr_guard.c``), with the in-memory
    ``<prefix>controller_update`` function for the numbers:

    1. a non-finite entry in any input or in ``dt`` -> ``WMR_GUARD_NONFINITE_INPUT``;
    2. ``dt < 0`` -> ``WMR_GUARD_BAD_ARGUMENT``;
    3. evaluate ``update``; ``det_kappa`` not finite -> ``WMR_GUARD_NONFINITE_OUTPUT``;
       ``|det_kappa| < settings.det_kappa_margin`` -> ``WMR_GUARD_SINGULAR_KAPPA``; the torque
       or a next state not finite -> ``WMR_GUARD_NONFINITE_OUTPUT``;
    4. ``|tau_raw_i| > settings.tau_bound`` for some ``i`` -> ``WMR_GUARD_SATURATED``, else
       ``WMR_GUARD_OK``.

    (The C code first returns ``WMR_GUARD_BAD_ARGUMENT`` for a null pointer, which has no
    counterpart here.)  A rejected sample (status >= 2) gives ``tau = 0`` and the states
    unchanged.

    Parameters
    ----------
    update : casadi.Function
        ``<prefix>controller_update`` of
        :func:`~wmr_symbolic.studies.c_export.build_functions`.
    inputs : mapping of str to array_like
        The controller inputs by name (``meas``, ``ref``, ``W``, ``eta``, ``t``); non-finite
        entries are allowed (that is what the guard is for).
    dt : float
        Step length [s].
    settings : GuardSettings

    Returns
    -------
    dict
        ``status`` (int), ``name`` (its macro), ``tau`` (2,) [N m] and ``states`` (``{name:
        array}``, the values after the sample).
    """
    if not isinstance(settings, GuardSettings):
        raise WMRTypeError(f"settings: expected GuardSettings, found {type(settings).__name__}")
    names = list(update.name_in())[:-2]
    missing = sorted(set(names) - set(inputs))
    if missing:
        raise WMRInputError(f"inputs: expected values for {names}, found none for {missing}")
    args = []
    for i, n in enumerate(names):
        a = as_array(inputs[n], f"inputs[{n!r}]", finite=False).reshape(-1)
        if a.size != update.nnz_in(i):
            raise ShapeError(f"inputs[{n!r}]: expected {update.nnz_in(i)} entries, found "
                             f"{a.size}")
        args.append(a)
    dt = float(dt)
    states = [n[:-5] for n in update.name_out() if n.endswith("_next")]
    before = {n: args[names.index(n)].copy() for n in states}
    code = {c[0]: c[1] for c in GUARD_STATUS}

    def result(status, tau=None, after=None):
        name = next(c[0] for c in GUARD_STATUS if c[1] == status)
        return {"status": status, "name": name,
                "tau": np.zeros(2) if tau is None else tau, "states": after or before}

    finite = all(np.all(np.isfinite(a)) for a in args) and np.isfinite(dt)
    if not finite:
        return result(code["WMR_GUARD_NONFINITE_INPUT"])
    if dt < 0:
        return result(code["WMR_GUARD_BAD_ARGUMENT"])
    out = dict(zip(update.name_out(), update.call(args + [dt, settings.tau_bound])))
    out = {k: np.array(v, dtype=float).ravel() for k, v in out.items()}
    det = float(out["det_kappa"][0])
    values = [out["tau"], out["tau_raw"]] + [out[n + "_next"] for n in states]
    if not np.isfinite(det):
        return result(code["WMR_GUARD_NONFINITE_OUTPUT"])
    if abs(det) < settings.det_kappa_margin:
        return result(code["WMR_GUARD_SINGULAR_KAPPA"])
    if not all(np.all(np.isfinite(v)) for v in values):
        return result(code["WMR_GUARD_NONFINITE_OUTPUT"])
    saturated = bool(np.any(np.abs(out["tau_raw"]) > settings.tau_bound))
    return result(code["WMR_GUARD_SATURATED" if saturated else "WMR_GUARD_OK"], out["tau"],
                  {n: out[n + "_next"] for n in states})


# ----------------------------------------------------------------------------------------------
# the guarded entry point from C
# ----------------------------------------------------------------------------------------------

def _guard_driver_source(update, prefix: str) -> str:
    """A C99 program: cases on stdin (inputs, then dt, per line), status/tau/states on stdout."""
    _, inputs, states = guard_signature(update, prefix)
    if inputs[0][2] != "vector":
        raise codegen.CodegenError(f"{prefix}controller_update: expected a vector first input "
                                   f"(meas), found {inputs[0][0]!r}")
    fn = prefix + "controller_guarded"
    decl = [f"  casadi_real {n}[{k}];" for n, k, kind in inputs if kind != "scalar"]
    decl += [f"  casadi_real {n};" for n, _, kind in inputs if kind == "scalar"]
    reads = []
    for n, k, kind in inputs:
        if kind == "scalar":
            reads.append(f"    if (scanf(\"%lf\", &{n}) != 1) return 2;")
        else:
            reads.append(f"    for (i = 0; i < {k}; ++i) if (scanf(\"%lf\", &{n}[i]) != 1) "
                         f"return 2;")
    call_args = ", ".join([n for n, _, _ in inputs] + ["dt", "tau"])
    null_args = ", ".join(["0"] + [n for n, _, _ in inputs[1:]] + ["dt", "tau"])
    no_tau = ", ".join([n for n, _, _ in inputs] + ["dt", "0"])
    prints = ["    printf(\"%d\", status);",
              "    for (i = 0; i < 2; ++i) printf(\" %.17g\", tau[i]);"]
    prints += [f"    for (i = 0; i < {k}; ++i) printf(\" %.17g\", {n}[i]);"
               for n, k, kind in inputs if kind == "state"]
    first = inputs[0][0]
    return "\n".join([
        f"/* Driver of {fn} (wmr_symbolic.studies.c_guard.build_guard_driver): one case per",
        "   line on stdin (the inputs in signature order, then dt; nan and inf allowed), one line",
        "   \"status tau states\" per case on stdout; then \"null <status> <tau...>\" for a null",
        "   input pointer and \"null_tau <status>\" for a null tau. */",
        "#include <stdio.h>", f"#include \"{GUARD_BASENAME}.h\"", "", "int main(void) {",
        *decl, "  casadi_real dt, tau[2];", "  int i, status;", "  for (;;) {",
        f"    if (scanf(\"%lf\", &{first}[0]) != 1) break;",
        *[r.replace("i = 0", "i = 1", 1) if idx == 0 else r for idx, r in enumerate(reads)],
        "    if (scanf(\"%lf\", &dt) != 1) return 2;",
        f"    status = {fn}({call_args});", *prints, "    printf(\"\\n\");", "  }",
        "  tau[0] = tau[1] = 1.0;",
        f"  status = {fn}({null_args});",
        "  printf(\"null %d %.17g %.17g\\n\", status, tau[0], tau[1]);",
        f"  printf(\"null_tau %d\\n\", {fn}({no_tau}));",
        "  return 0;", "}", ""])


def build_guard_driver(*, generated_dir, update, prefix: str = PREFIX, out_dir,
                       sanitize: bool = False, compiler: str = "cc") -> Path:
    """Build a C program that calls ``<prefix>controller_guarded`` on cases read from stdin.

    Compiled from ``wmr.c``, ``wmr_guard.c`` and the driver with the strict flags
    (``-std=c99 -pedantic -Wall -Wextra -Werror -O2``), with AddressSanitizer and UBSan if
    ``sanitize``.  :func:`run_guard_cases` runs it.

    Parameters
    ----------
    generated_dir : path-like
        Folder written by :func:`wmr_symbolic.studies.c_folder.write_codegen`.
    update : casadi.Function
        ``<prefix>controller_update`` (for the signature).
    prefix : str
        Prefix of the configuration (``wmr_`` or ``wmr_learned_``).
    out_dir : path-like
        Folder of the driver source and executable.
    sanitize : bool
        Build with ``-fsanitize=address,undefined``.
    compiler : str
        The C compiler.

    Returns
    -------
    pathlib.Path
        The executable.
    """
    gen = Path(generated_dir)
    sources = [gen / (BASENAME + ".c"), gen / (GUARD_BASENAME + ".c")]
    if not all(f.is_file() for f in sources):
        raise WMRInputError(f"generated_dir: expected {BASENAME}.c and {GUARD_BASENAME}.c in "
                            f"{str(gen)!r}, found them missing")
    out = artifacts.check_writable(out_dir)
    name = f"{prefix}guard_driver" + ("_asan" if sanitize else "")
    driver = out / (name + ".c")
    driver.write_text(_guard_driver_source(update, prefix), encoding="utf-8")
    return cverify.build_program([driver, *sources], out_dir=out, name=name,
                                 include_dirs=[gen], sanitize=sanitize,
                                 optimize="-O1" if sanitize else "-O2", compiler=compiler)


def run_guard_cases(exe, cases, *, update, sanitized: bool = False) -> dict:
    """Run a driver of :func:`build_guard_driver` on cases and parse what it prints.

    Parameters
    ----------
    exe : path-like
        The driver.
    cases : sequence of (dict, float)
        ``(inputs, dt)`` per case, ``inputs`` the controller inputs by name (as for
        :func:`guarded_reference`); NaN and Inf allowed.
    update : casadi.Function
        ``<prefix>controller_update`` (for the sizes).
    sanitized : bool
        The driver was built with ``sanitize=True`` (any sanitizer report is an error).

    Returns
    -------
    dict
        ``results``: per case ``{"status", "tau", "states"}``; ``null_input``: ``(status,
        tau)`` of a call with a null ``meas``; ``null_tau``: the status of a call with a null
        ``tau``.
    """
    _, inputs, states = guard_signature(update, PREFIX)
    lines = []
    for i, case in enumerate(cases):
        if not isinstance(case, (tuple, list)) or len(case) != 2:
            raise WMRTypeError(f"cases[{i}]: expected a pair (inputs, dt), found {case!r}")
        values, dt = case
        row = []
        for n, k, _ in inputs:
            v = np.atleast_1d(np.asarray(values[n], dtype=float)).ravel()
            if v.size != k:
                raise WMRInputError(f"cases[{i}][{n!r}]: expected {k} entries, found {v.size}")
            row += [repr(float(x)) for x in v]
        lines.append(" ".join(row + [repr(float(dt))]))
    out = cverify.run_program(exe, stdin="\n".join(lines) + "\n", sanitized=sanitized)
    rows = out.strip().splitlines()
    if len(rows) != len(cases) + 2:
        raise codegen.CodegenError(f"{Path(exe).name}: expected {len(cases) + 2} output lines, "
                                   f"found {len(rows)}")
    sizes = {n: k for n, k, kind in inputs if kind == "state"}
    results = []
    for row in rows[:len(cases)]:
        v = row.split()
        status, vals = int(v[0]), np.array([float(x) for x in v[1:]])
        res, pos = {"status": status, "tau": vals[:2], "states": {}}, 2
        for n in states:
            res["states"][n] = vals[pos:pos + sizes[n]]
            pos += sizes[n]
        results.append(res)
    null = rows[-2].split()
    return {"results": results,
            "null_input": (int(null[1]), np.array([float(null[2]), float(null[3])])),
            "null_tau": int(rows[-1].split()[1])}
