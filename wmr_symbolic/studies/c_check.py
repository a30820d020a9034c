"""The checks of the exported C: compiled functions against the in-memory ones.

:func:`verify_functions` compares one compiled library with its CasADi functions on random
inputs (:data:`~wmr_symbolic.studies.c_export.INPUT_RANGES`); :func:`check_round_trip` is what
``wmr codegen`` runs before it writes anything: every library of the folder compiled with the
strict flags, each function compared, the examples compiled.  A failing check raises
:class:`CodegenCheckFailure`.
"""

from __future__ import annotations

import numpy as np

from wmr_symbolic.core.errors import NumericalFailure, WMRInputError
from wmr_symbolic.engines import build, cverify
from wmr_symbolic.studies.c_export import (
    BASENAME,
    EXAMPLE_BASENAME,
    EXAMPLE_PREFIX,
    INPUT_RANGES,
    PREFIX,
    _canonical,
)

# ----------------------------------------------------------------------------------------------
# verification
# ----------------------------------------------------------------------------------------------

def _sample(f, fname: str, n: int, rng) -> list[np.ndarray]:
    """Inputs of ``f`` for ``n`` samples side by side, per-row ranges of :data:`INPUT_RANGES`."""
    spec = INPUT_RANGES.get(fname, INPUT_RANGES.get(_canonical(fname), {}))
    out = []
    for i in range(f.n_in()):
        r, c = f.size_in(i)
        rng_i = spec.get(f.name_in(i), [(-1.0, 1.0)])
        if callable(rng_i):   # ranges by the number of rows (the closed-loop state z)
            rng_i = rng_i(r)
        if len(rng_i) == 1:
            rng_i = rng_i * r
        if len(rng_i) != r:
            raise WMRInputError(f"INPUT_RANGES[{fname!r}][{f.name_in(i)!r}]: expected 1 or {r} "
                                f"pairs, found {len(rng_i)}")
        lo = np.array([a for a, _ in rng_i])[:, None]
        hi = np.array([b for _, b in rng_i])[:, None]
        out.append(lo + (hi - lo) * rng.uniform(size=(r, c * n)))
    return out


def verify_functions(so_path, functions, *, n_samples: int = 1000, seed: int = 0,
                     rtol: float = 1e-12, raise_on_failure: bool = True,
                     prefix: str = PREFIX) -> dict:
    """Compare the compiled functions (``casadi.external``) with the in-memory ones.

    The comparison of :func:`wmr_symbolic.engines.cverify.compare_external` (the loop of
    ``verify_external``: same error definition ``|a - b| / max(1, |b|)``, I/O names, sparsity
    and type sizes checked), with the per-entry input ranges of :data:`INPUT_RANGES` (e.g. the
    plant parameters ±20 % around Table 1) and a stricter rule: a function passes only if its
    relative error is at most ``rtol`` **and** none of its in-memory outputs is non-finite.

    Parameters
    ----------
    so_path : path-like
        Shared object built from ``wmr.c``.
    functions : dict of str to casadi.Function
        From :func:`build_functions`.
    n_samples : int
        Random input sets per function.
    seed : int
        Seed of ``numpy.random.default_rng``.
    rtol : float
        Bound on the relative error.
    raise_on_failure : bool
        Raise :class:`~wmr_symbolic.core.errors.NumericalFailure` if a function fails.
    prefix : str
        Symbol prefix of the library (``wmr_``; the example's :data:`EXAMPLE_PREFIX`).

    Returns
    -------
    dict
        ``{"passed", "rtol", "n_samples", "seed", "functions": {name: {"max_abs_error",
        "max_rel_error", "nonfinite_reference", "passed"}}}``.

    Raises
    ------
    wmr_symbolic.engines.build.CodegenError
        The library does not match the functions (type sizes, I/O names, sparsity).
    wmr_symbolic.core.errors.NumericalFailure
        ``cause="codegen_mismatch"``: some function fails (if ``raise_on_failure``).
    """
    errors = cverify.compare_external(so_path, functions, n_samples=n_samples, seed=seed,
                                      sampler=_sample, prefix=prefix)
    report = {"rtol": float(rtol), "n_samples": n_samples, "seed": seed, "functions": {}}
    failed = []
    for name, err in errors.items():
        ok = err["max_rel_error"] <= rtol and err["nonfinite_reference"] == 0
        report["functions"][name] = {**err, "passed": bool(ok)}
        if not ok:
            failed.append(f"{name} (max rel error {err['max_rel_error']:.3g}, "
                          f"{err['nonfinite_reference']} non-finite)")
    report["passed"] = not failed
    if failed and raise_on_failure:
        raise NumericalFailure("codegen_mismatch", "compiled WMR code differs from the "
                               f"in-memory functions by more than rtol = {rtol:g}: "
                               + ", ".join(failed), where="verify_functions")
    return report


# ----------------------------------------------------------------------------------------------
# the round-trip check of ``wmr codegen``
# ----------------------------------------------------------------------------------------------

#: Settings of the round-trip check of :func:`check_round_trip` (``wmr codegen``): random input
#: sets per function, seed, bound on the relative error, optimisation of the compiled code.
CHECK_SETTINGS = {"n_samples": 1000, "seed": 0, "rtol": 1e-12, "optimize": "-O2"}


class CodegenCheckFailure(NumericalFailure):
    """The round-trip check of the generated C failed (``cause="codegen_check_failed"``).

    Attributes
    ----------
    function : str
        The C function (or the file that does not compile).
    output : str or None
        The output with the largest error (None for a compiler failure).
    detail : str
        What was found.
    """

    def __init__(self, *, function: str, output, detail: str):
        self.function, self.output, self.detail = function, output, detail
        what = function + ("" if output is None else f" output {output}")
        super().__init__("codegen_check_failed", f"{what}: {detail}", where="check_round_trip")

    def __reduce__(self):
        return (_rebuild_check_failure, (self.function, self.output, self.detail))


def _rebuild_check_failure(function, output, detail):
    return CodegenCheckFailure(function=function, output=output, detail=detail)


def _first_error_line(exc) -> str:
    lines = [ln.strip() for ln in (exc.stderr or "").splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error" in ln]
    return (errors or lines or [str(exc).splitlines()[0]])[0]


def _compiled(what: str, action):
    """``action()``; a compiler that ran and rejected the code is a check failure, a compiler
    that could not run (missing, timed out) stays a :class:`CompileError`."""
    try:
        return action()
    except build.CompileError as exc:
        if exc.returncode is None:
            raise
        raise CodegenCheckFailure(function=what, output=None,
                                  detail=f"does not compile with {' '.join(build.DEFAULT_FLAGS)}"
                                         f": {_first_error_line(exc)}") from exc


def _verify_each(so, functions, *, prefix: str) -> dict:
    """:func:`verify_functions` one function at a time; the first failure raises."""
    s = CHECK_SETTINGS
    out = {}
    for name, f in functions.items():
        try:
            rep = verify_functions(so, {name: f}, n_samples=s["n_samples"], seed=s["seed"],
                                   rtol=s["rtol"], raise_on_failure=False, prefix=prefix)
        except build.CodegenError as exc:
            raise CodegenCheckFailure(function=name, output=None,
                                      detail=" ".join(str(exc).split())) from exc
        r = rep["functions"][name]
        if not r["passed"]:
            if r["nonfinite_reference"]:
                detail = (f"{r['nonfinite_reference']} non-finite in-memory values on "
                          f"{s['n_samples']} random inputs (seed {s['seed']})")
            else:
                detail = (f"compiled C differs from the in-memory function by "
                          f"{r['max_rel_error']:.3g} (relative error |a - b| / max(1, |b|), "
                          f"bound {s['rtol']:g}) on {s['n_samples']} random inputs (seed "
                          f"{s['seed']})")
            raise CodegenCheckFailure(function=name, output=r["worst_output"], detail=detail)
        out[name] = r
    return out


def check_round_trip(folder, functions, *, example_functions, compiler: str = "cc") -> dict:
    """The check ``wmr codegen`` runs on its staged folder before it writes anything.

    1. ``wmr.c`` with ``wmr_guard.c`` compiled into one shared object with the strict flags
       (``-std=c99 -pedantic -Wall -Wextra -Werror``, :data:`CHECK_SETTINGS` ``optimize``),
       :func:`wmr_symbolic.engines.build.compile_shared`;
    2. every exported function loaded from it with ``casadi.external`` and compared with the
       in-memory ``casadi.Function`` on random inputs (:func:`verify_functions`: the ranges
       of :data:`INPUT_RANGES`, :data:`CHECK_SETTINGS` samples, seed and bound);
    3. the same for the example's ``example/signals.c`` (``example_functions``);
    4. ``example/main.c`` and ``example/guarded.c`` compiled with the strict flags.

    Parameters
    ----------
    folder : path-like
        The (staged) folder of :func:`wmr_symbolic.studies.c_folder.write_codegen`.
    functions : dict of str to casadi.Function
        The functions in ``wmr.c`` (:func:`build_functions`).
    example_functions : dict of str to casadi.Function
        The functions in ``example/signals.c``.
    compiler : str
        The C compiler.

    Returns
    -------
    dict
        ``{"settings": CHECK_SETTINGS, "functions": {name: errors}}`` (the errors of
        :func:`verify_functions` per function).

    Raises
    ------
    CodegenCheckFailure
        A file does not compile, or a function differs (or its in-memory values are not
        finite on the sampled inputs).
    wmr_symbolic.engines.build.CompileError
        The compiler could not run at all.
    """
    import tempfile
    from pathlib import Path

    gen = Path(folder)
    opt = CHECK_SETTINGS["optimize"]
    with tempfile.TemporaryDirectory(prefix="wmr-check-") as tmp:
        so = _compiled(f"{BASENAME}.c", lambda: build.compile_shared(
            gen / f"{BASENAME}.c", out_dir=tmp, optimize=opt, compiler=compiler,
            extra_sources=[gen / "wmr_guard.c"]))
        report = _verify_each(so, functions, prefix=PREFIX)
        ex = gen / "example"
        sig = _compiled(f"example/{EXAMPLE_BASENAME}.c", lambda: build.compile_shared(
            ex / f"{EXAMPLE_BASENAME}.c", out_dir=Path(tmp) / "example", optimize=opt,
            compiler=compiler))
        report.update(_verify_each(sig, example_functions, prefix=EXAMPLE_PREFIX))
        for name in ("main.c", "guarded.c"):
            _compiled(f"example/{name}", lambda name=name: build.run_compiler(
                [compiler, *build.DEFAULT_FLAGS, opt, f"-I{gen}", f"-I{ex}", "-c", ex / name,
                 "-o", Path(tmp) / (name + ".o")], what=f"compiling example/{name}"))
    return {"settings": dict(CHECK_SETTINGS), "functions": report}
