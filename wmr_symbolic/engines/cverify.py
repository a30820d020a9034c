"""Checking generated C code: compiled against in-memory functions, and under the sanitizers.

The shared object of :func:`wmr_symbolic.engines.build.compile_shared` is loaded with
:func:`casadi.external` and compared with the in-memory functions on seeded random inputs
(:func:`compare_external` returns the errors, :func:`verify_external` also applies a relative
tolerance); the library's ``casadi_int``/``casadi_real`` sizes are checked through :mod:`ctypes`
before it is loaded.  :func:`sanitizer_check` runs the generated code under AddressSanitizer and
UndefinedBehaviorSanitizer from a small C driver that allocates exactly the documented work
arrays (:func:`sanitizer_available` says whether that is possible here); :func:`build_program`
and :func:`run_program` build and run any other C driver the same way, with or without the
sanitizers.  Like
:mod:`wmr_symbolic.engines.codegen` it knows nothing about the wheeled mobile robot.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import NumericalFailure, WMRInputError, WMRTypeError
from wmr_symbolic.engines.build import (
    DEFAULT_FLAGS,
    SANITIZE_FLAGS,
    CodegenError,
    CompileError,
    exported_symbols,
    run_compiler,
)
from wmr_symbolic.engines.codegen import CASADI_INT, CASADI_REAL, normalize_functions

__all__ = ["compare_external", "verify_external", "sanitizer_available", "sanitizer_check",
           "build_program", "run_program"]


# ----------------------------------------------------------------------------------------------
# verification
# ----------------------------------------------------------------------------------------------

def _check_type_sizes(so_path: Path, prefix_guess: str | None):
    """Reject a library whose casadi_int/casadi_real differ from what casadi.external expects."""
    syms = exported_symbols(so_path)
    int_syms = [s for s in syms if s.endswith("casadi_int_size")]
    real_syms = [s for s in syms if s.endswith("casadi_real_size")]
    if prefix_guess is not None:
        int_syms = [s for s in int_syms if s == prefix_guess + "casadi_int_size"] or int_syms
        real_syms = [s for s in real_syms if s == prefix_guess + "casadi_real_size"] or real_syms
    if len(int_syms) != 1 or len(real_syms) != 1:
        raise CodegenError(f"{so_path.name}: expected one *casadi_int_size and one "
                           f"*casadi_real_size symbol, found {int_syms + real_syms}")
    lib = ctypes.CDLL(str(so_path))
    try:
        isz = int(getattr(lib, int_syms[0])())
        rsz = int(getattr(lib, real_syms[0])())
    finally:
        del lib
    want_i, want_r = ctypes.sizeof(ctypes.c_longlong), ctypes.sizeof(ctypes.c_double)
    if (isz, rsz) != (want_i, want_r):
        raise CodegenError(f"{so_path.name}: expected sizeof(casadi_int) = {want_i} and "
                           f"sizeof(casadi_real) = {want_r} (what casadi.external passes), found "
                           f"{isz} and {rsz}; generate with casadi_int='{CASADI_INT}' and "
                           f"casadi_real='{CASADI_REAL}'")


def _range_for(ranges, fname: str, iname: str):
    lo_hi = (-1.0, 1.0)
    if ranges is not None:
        if f"{fname}.{iname}" in ranges:
            lo_hi = ranges[f"{fname}.{iname}"]
        elif iname in ranges:
            lo_hi = ranges[iname]
    try:
        lo, hi = (float(v) for v in lo_hi)
    except (TypeError, ValueError) as exc:
        raise WMRInputError(f"ranges[{iname!r}]: expected a pair (low, high), found "
                            f"{lo_hi!r}") from exc
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise WMRInputError(f"ranges[{iname!r}]: expected finite low <= high, found {lo_hi!r}")
    return lo, hi


def _samples(f, fname: str, n: int, rng, ranges) -> list[np.ndarray]:
    """Dense random inputs, the samples side by side: input i has shape (rows, cols * n)."""
    out = []
    for i in range(f.n_in()):
        sp = f.sparsity_in(i)
        lo, hi = _range_for(ranges, fname, f.name_in(i))
        out.append(rng.uniform(lo, hi, size=(sp.size1(), sp.size2() * n)))
    return out


def _compare(a: np.ndarray, b: np.ndarray):
    """Max abs and rel error of ``a`` against reference ``b``; equal non-finite entries match."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    finite = np.isfinite(a) & np.isfinite(b)
    bad = ~same & ~finite
    if np.any(bad):
        return float("inf"), float("inf"), int(np.count_nonzero(~np.isfinite(b)))
    diff = np.where(finite, np.abs(a - b), 0.0)
    rel = diff / np.maximum(1.0, np.abs(np.where(finite, b, 0.0)))
    return (float(diff.max(initial=0.0)), float(rel.max(initial=0.0)),
            int(np.count_nonzero(~np.isfinite(b))))


def _check_so_and_samples(so_path, n_samples) -> Path:
    """``so_path`` as an existing file and ``n_samples`` as an integer >= 1 (checked first)."""
    so = Path(so_path)
    if not so.is_file():
        raise WMRInputError(f"so_path: expected an existing shared object, found {str(so)!r}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
        raise WMRInputError(f"n_samples: expected an integer >= 1, found {n_samples!r}")
    return so


def compare_external(so_path, functions, *, n_samples: int = 1000, seed: int = 0, ranges=None,
                     sampler=None, prefix: str | None = "wmr_") -> dict:
    """Errors of compiled functions, loaded with :func:`casadi.external`, against the originals.

    The comparison loop of :func:`verify_external` (same checks, sampling order and error
    definition) without its pass/fail rule, for callers that draw their inputs differently or
    judge the errors more strictly.

    Parameters
    ----------
    so_path, functions, n_samples, seed, prefix
        As in :func:`verify_external`.
    ranges : mapping, optional
        As in :func:`verify_external`; only without ``sampler``.
    sampler : callable, optional
        ``sampler(function, name, n_samples, rng)`` returning the inputs of ``function`` (C name
        ``name``) for ``n_samples`` samples side by side (input ``i`` as an array of shape
        ``(rows_i, cols_i * n_samples)``) drawn from the generator ``rng``; default: uniform in
        ``ranges``.

    Returns
    -------
    dict
        ``{name: {"max_abs_error", "max_rel_error", "nonfinite_reference", "worst_output"}}``
        in the order of ``functions`` (``nonfinite_reference``: non-finite in-memory output
        entries; ``worst_output``: the name of the output with the largest relative error, or
        the first one with a non-finite in-memory entry).

    Raises
    ------
    wmr_symbolic.engines.build.CodegenError
        As in :func:`verify_external`.
    """
    import casadi as ca
    so = _check_so_and_samples(so_path, n_samples)
    if sampler is None:
        def sampler(f, name, n, rng):
            return _samples(f, name, n, rng, ranges)
    elif not callable(sampler):
        raise WMRTypeError(f"sampler: expected a callable or None, found "
                           f"{type(sampler).__name__}")
    elif ranges is not None:
        raise WMRInputError(f"ranges: expected None when a sampler is given, found {ranges!r}")
    funcs = normalize_functions(functions, prefix=None)
    _check_type_sizes(so, prefix)
    rng = np.random.default_rng(seed)
    errors = {}
    for name, f in funcs.items():
        try:
            ext = ca.external(name, str(so))
        except RuntimeError as exc:
            raise CodegenError(f"{so.name}: expected an entry point {name!r} loadable with "
                               f"casadi.external, found error: {exc}") from exc
        if list(ext.name_in()) != list(f.name_in()) or list(ext.name_out()) != list(f.name_out()):
            raise CodegenError(f"{name}: expected I/O names {f.name_in()} -> {f.name_out()}, "
                               f"found {ext.name_in()} -> {ext.name_out()}")
        for i in range(f.n_in()):
            if ext.sparsity_in(i) != f.sparsity_in(i):
                raise CodegenError(f"{name}: expected the sparsity of input {f.name_in(i)!r} "
                                   f"to match the in-memory function, found a different one")
        for i in range(f.n_out()):
            if ext.sparsity_out(i) != f.sparsity_out(i):
                raise CodegenError(f"{name}: expected the sparsity of output {f.name_out(i)!r}"
                                   f" to match the in-memory function, found a different one")
        args = sampler(f, name, n_samples, rng)
        ref = f.map(n_samples)(*args) if n_samples > 1 else f(*args)
        got = ext.map(n_samples)(*args) if n_samples > 1 else ext(*args)
        if f.n_out() == 1:
            ref, got = [ref], [got]
        max_abs = max_rel = 0.0
        nonfinite = 0
        worst = None
        for j, (r_, g_) in enumerate(zip(ref, got)):
            a_, r_e, nf = _compare(np.array(ca.DM(g_).full()), np.array(ca.DM(r_).full()))
            if worst is None or r_e > max_rel or (nf and not nonfinite):
                worst = f.name_out(j)
            max_abs, max_rel, nonfinite = max(max_abs, a_), max(max_rel, r_e), nonfinite + nf
        errors[name] = {"max_abs_error": max_abs, "max_rel_error": max_rel,
                        "nonfinite_reference": nonfinite, "worst_output": worst}
    return errors


def verify_external(so_path, functions, *, n_samples: int = 1000, seed: int = 0,
                    rtol: float = 1e-12, ranges=None, prefix: str | None = "wmr_",
                    raise_on_failure: bool = True) -> dict:
    """Compare compiled functions, loaded with :func:`casadi.external`, with the originals.

    Each function is evaluated (with ``Function.map``) on ``n_samples`` random inputs drawn
    uniformly from ``ranges`` with ``numpy.random.default_rng(seed)``, in the order of
    ``functions`` and of their inputs, by the in-memory function and by the external one
    (:func:`compare_external`).  The error of an output entry ``a`` (compiled) against ``b``
    (in-memory) is

    * absolute: ``|a - b|``,
    * relative: ``|a - b| / max(1, |b|)`` (absolute near zero, relative for large values).

    Entries that are non-finite in both with the same value (``inf``/``-inf``/``nan``) match;
    any other non-finite entry is an infinite error.

    Parameters
    ----------
    so_path : path-like
        Shared object from :func:`~wmr_symbolic.engines.build.compile_shared` (not a
        sanitizer build).
    functions : dict or list of casadi.Function
        As given to :func:`~wmr_symbolic.engines.codegen.generate_c`.
    n_samples : int
        Number of random input sets per function.
    seed : int
        Seed of the random generator.
    rtol : float
        Bound on the maximum relative error.
    ranges : mapping, optional
        ``{input_name: (low, high)}`` or ``{"function.input": (low, high)}`` (the latter wins);
        default ``(-1, 1)`` for every input.
    prefix : str or None
        Symbol prefix, used to find ``<prefix>casadi_int_size``; ``None`` accepts any.
    raise_on_failure : bool
        Raise :class:`~wmr_symbolic.core.errors.NumericalFailure` if a function exceeds ``rtol``.

    Returns
    -------
    dict
        ``{"passed", "rtol", "n_samples", "seed", "error_definition", "functions": {name:
        {"max_abs_error", "max_rel_error", "nonfinite_reference", "worst_output",
        "passed"}}}``.

    Raises
    ------
    wmr_symbolic.engines.build.CodegenError
        The library has the wrong ``casadi_int``/``casadi_real`` size, or an external function
        differs from the in-memory one in its I/O names or sparsity.
    wmr_symbolic.core.errors.NumericalFailure
        ``cause="codegen_mismatch"``: some function exceeds ``rtol`` (if ``raise_on_failure``).
    """
    _check_so_and_samples(so_path, n_samples)
    if not isinstance(rtol, (int, float)) or not rtol > 0:
        raise WMRInputError(f"rtol: expected a number > 0, found {rtol!r}")
    errors = compare_external(so_path, functions, n_samples=n_samples, seed=seed, ranges=ranges,
                              prefix=prefix)
    report = {"rtol": float(rtol), "n_samples": n_samples, "seed": seed,
              "error_definition": "abs = |a - b|, rel = |a - b| / max(1, |b|); a = compiled, "
                                  "b = in-memory", "functions": {}}
    failed = []
    for name, err in errors.items():
        ok = err["max_rel_error"] <= rtol
        report["functions"][name] = {**err, "passed": bool(ok)}
        if not ok:
            failed.append(f"{name} (max rel error {err['max_rel_error']:.3g})")
    report["passed"] = not failed
    if failed and raise_on_failure:
        raise NumericalFailure("codegen_mismatch",
                               f"compiled code differs from the in-memory functions by more "
                               f"than rtol = {rtol:g}: " + ", ".join(failed),
                               where="verify_external")
    return report


# ----------------------------------------------------------------------------------------------
# sanitizers
# ----------------------------------------------------------------------------------------------

def sanitizer_available(*, compiler: str = "cc") -> tuple[bool, str]:
    """Whether ``-fsanitize=address,undefined`` programs can be built and run here.

    Returns
    -------
    (bool, str)
        Availability and, if unavailable, the reason (compiler stderr or run failure).
    """
    with tempfile.TemporaryDirectory(prefix="wmr-asan-probe-") as tmp:
        src = Path(tmp, "probe.c")
        src.write_text("int main(void) { return 0; }\n")
        exe = Path(tmp, "probe")
        try:
            run_compiler([compiler, *SANITIZE_FLAGS, "-o", exe, src], what="sanitizer probe",
                         timeout=120)
        except CompileError as exc:
            if exc.returncode is None:  # no compiler, or it timed out
                return False, str(exc)
            return False, ("the compiler cannot link -fsanitize=address,undefined programs "
                           "(sanitizer runtime missing?): " + exc.stderr.strip()[-500:])
        env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0")
        try:
            run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, env=env)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return False, f"a sanitizer-instrumented program cannot run here: {exc}"
        if run.returncode != 0:
            return False, ("a sanitizer-instrumented program fails to run here: "
                           + run.stderr.strip()[-500:])
    return True, ""


def build_program(sources, *, out_dir, name: str, include_dirs=(), sanitize: bool = False,
                  flags=DEFAULT_FLAGS, optimize: str = "-O2", compiler: str = "cc",
                  timeout: float = 600.0) -> Path:
    """Compile C sources into an executable ``<out_dir>/<name>``.

    Runs ``cc <flags> <optimize> [-fsanitize=address,undefined -fno-sanitize-recover=all
    -fno-omit-frame-pointer -g] -I<dir>... -o <out_dir>/<name> <sources> -lm``.

    Parameters
    ----------
    sources : sequence of path-like
        C files (a driver with ``main`` and the generated code).
    out_dir : path-like
        Folder of the executable (created if needed).
    name : str
        File name of the executable.
    include_dirs : sequence of path-like
        ``-I`` folders.
    sanitize : bool
        Build with AddressSanitizer and UBSan (see :func:`sanitizer_available`).
    flags : sequence of str
        Warning/standard flags; the default treats every warning as an error.
    optimize : str
        Optimisation flag.
    compiler : str
        The C compiler command.
    timeout : float
        Seconds allowed for the compiler.

    Returns
    -------
    pathlib.Path
        The executable.

    Raises
    ------
    wmr_symbolic.engines.build.CompileError
        The compiler failed (its stderr is in the message).
    """
    srcs = [Path(x) for x in sources]
    missing = [str(x) for x in srcs if not x.is_file()]
    if not srcs or missing:
        raise WMRInputError(f"sources: expected existing C files, found {missing or 'none'}")
    if not isinstance(name, str) or not name or "/" in name:
        raise WMRInputError(f"name: expected a file name, found {name!r}")
    exe = artifacts.check_writable(out_dir) / name
    cmd = [compiler, *flags, *([optimize] if optimize else []),
           *(SANITIZE_FLAGS if sanitize else ()),
           *(f"-I{d}" for d in include_dirs), "-o", exe, *srcs, "-lm"]
    run_compiler(cmd, what=f"compiling {name}", timeout=timeout)
    return exe


def run_program(exe, *, stdin: str = "", args=(), sanitized: bool = False,
                timeout: float = 600.0) -> str:
    """Run an executable from :func:`build_program` and return its standard output.

    Parameters
    ----------
    exe : path-like
        The executable.
    stdin : str
        Text fed to its standard input.
    args : sequence
        Command-line arguments.
    sanitized : bool
        It was built with ``sanitize=True``: run it with the sanitizer options of
        :func:`sanitizer_check` and treat any sanitizer report on stderr as a failure.
    timeout : float
        Seconds allowed.

    Returns
    -------
    str
        The standard output.

    Raises
    ------
    wmr_symbolic.engines.build.CompileError
        Non-zero exit status, a sanitizer report or a time-out (stderr in the message).
    """
    env = None
    if sanitized:
        env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0",
                   UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    cmd = [str(exe), *(str(a) for a in args)]
    try:
        run = subprocess.run(cmd, input=stdin, capture_output=True, text=True,
                             timeout=timeout, env=env)
    except subprocess.TimeoutExpired as exc:
        raise CompileError(f"running {Path(exe).name}: timed out after {timeout:g} s",
                           command=cmd) from exc
    except OSError as exc:
        raise CompileError(f"running {Path(exe).name}: expected an executable, found error "
                           f"{exc}", command=cmd) from exc
    report = sanitized and ("runtime error" in run.stderr or "Sanitizer" in run.stderr)
    if run.returncode != 0 or report:
        what = " under the sanitizers" if sanitized else ""
        raise CompileError(f"running {Path(exe).name}{what}: expected exit status 0 and no "
                           f"report, found exit status {run.returncode}", command=cmd,
                           returncode=run.returncode, stderr=run.stderr)
    return run.stdout


def _c_double(x: float) -> str:
    return repr(float(x)) if np.isfinite(x) else "0.0"


def _driver_source(header: str, funcs: dict, data: dict) -> str:
    """A C99 program that calls each function through the documented API and prints results."""
    lines = ["/* Sanitizer driver generated by wmr_symbolic.engines.cverify.sanitizer_check. */",
             "#include <stdio.h>", f'#include "{header}"', "", "int main(void) {",
             "  casadi_int n_arg, n_res, n_iw, n_w;", "  int s, k, mem;"]
    for fi, (name, f) in enumerate(funcs.items()):
        samples = data[name]
        n = len(samples)
        lines.append("  {")
        for i in range(f.n_in()):
            vals = [v for smp in samples for v in smp[i]]
            nnz = int(f.sparsity_in(i).nnz())
            body = ", ".join(_c_double(v) for v in vals) if vals else "0.0"
            lines.append(f"    static const casadi_real in{i}[{max(1, nnz * n)}] = {{{body}}};")
        for j in range(f.n_out()):
            lines.append(f"    casadi_real out{j}[{max(1, int(f.sparsity_out(j).nnz()))}];")
        lines += [f"    const casadi_real* arg[{name}_SZ_ARG > 0 ? {name}_SZ_ARG : 1];",
                  f"    casadi_real* res[{name}_SZ_RES > 0 ? {name}_SZ_RES : 1];",
                  f"    casadi_int iw[{name}_SZ_IW > 0 ? {name}_SZ_IW : 1];",
                  f"    casadi_real w[{name}_SZ_W > 0 ? {name}_SZ_W : 1];",
                  f"    {name}_work(&n_arg, &n_res, &n_iw, &n_w);",
                  f"    if (n_arg != {name}_SZ_ARG || n_res != {name}_SZ_RES || "
                  f"n_iw != {name}_SZ_IW || n_w != {name}_SZ_W) return {10 + fi};",
                  f"    {name}_incref();",
                  f"    mem = {name}_checkout();",
                  f"    for (s = 0; s < {n}; ++s) {{"]
        for i in range(f.n_in()):
            nnz = int(f.sparsity_in(i).nnz())
            lines.append(f"      arg[{i}] = in{i} + s * {nnz};")
        for j in range(f.n_out()):
            lines.append(f"      res[{j}] = out{j};")
        lines.append(f"      if ({name}(arg, res, iw, w, mem) != 0) return {100 + fi};")
        for j in range(f.n_out()):
            nnz = int(f.sparsity_out(j).nnz())
            lines.append(f'      for (k = 0; k < {nnz}; ++k) printf("%.17g\\n", out{j}[k]);')
        lines += ["    }", f"    {name}_release(mem);", f"    {name}_decref();", "  }"]
    lines += ["  return 0;", "}", ""]
    return "\n".join(lines)


def sanitizer_check(c_file, functions, *, out_dir, n_samples: int = 16, seed: int = 0,
                    rtol: float = 1e-12, ranges=None, compiler: str = "cc",
                    flags=DEFAULT_FLAGS, timeout: float = 600.0) -> dict:
    """Run the generated code under AddressSanitizer and UBSan from a C driver.

    Writes ``<out_dir>/<stem>_asan_driver.c``, a C99 program that, for every function, checks
    ``F_work`` against the manifest sizes, calls ``F_incref``/``F_checkout``, evaluates ``F`` on
    ``n_samples`` random inputs with caller-owned stack work arrays of **exactly** the sizes
    ``F_work`` reports (so any overrun is a stack-buffer-overflow ASan reports), then
    ``F_release``/``F_decref``.  It is compiled together with ``c_file`` using ``flags`` and
    ``-fsanitize=address,undefined -fno-sanitize-recover=all``, run, and its printed outputs
    are compared with the in-memory functions (relative error as in :func:`verify_external`).

    Parameters
    ----------
    c_file : path-like
        Generated C file; its header ``<stem>.h`` must be next to it.
    functions : dict or list of casadi.Function
        As given to :func:`~wmr_symbolic.engines.codegen.generate_c`.
    out_dir : path-like
        Folder for the driver source and executable.
    n_samples, seed, rtol, ranges
        As in :func:`verify_external`.
    compiler : str
        The C compiler command.
    flags : sequence of str
        Warning/standard flags.
    timeout : float
        Seconds allowed for compiling and for running.

    Returns
    -------
    dict
        ``{"passed", "max_rel_error", "executable", "functions": {name: max_rel_error}}``.

    Raises
    ------
    wmr_symbolic.engines.build.CompileError
        The driver does not compile, or the sanitized run fails (the sanitizer report is in
        ``stderr``).
    wmr_symbolic.core.errors.NumericalFailure
        The outputs differ from the in-memory functions by more than ``rtol``.
    """
    import casadi as ca
    c_path = Path(c_file)
    h_path = c_path.with_suffix(".h")
    if not c_path.is_file() or not h_path.is_file():
        raise WMRInputError(f"c_file: expected a C file with its header next to it, found "
                            f"{str(c_path)!r} (header exists: {h_path.is_file()})")
    funcs = normalize_functions(functions, prefix=None)
    out = artifacts.check_writable(out_dir)
    rng = np.random.default_rng(seed)
    data, refs = {}, {}
    for name, f in funcs.items():
        args = _samples(f, name, n_samples, rng, ranges)
        per_sample, per_ref = [], []
        for s in range(n_samples):
            xs = []
            for i, a in enumerate(args):
                sp = f.sparsity_in(i)
                block = a[:, s * sp.size2():(s + 1) * sp.size2()]
                xs.append(np.array(ca.DM(block).full()))
            nzs = [np.array(ca.DM(ca.project(ca.DM(x), f.sparsity_in(i))).nonzeros())
                   for i, x in enumerate(xs)]
            res = f(*xs)
            res = [res] if f.n_out() == 1 else list(res)
            per_sample.append(nzs)
            per_ref.append(np.concatenate(
                [np.array(ca.DM(ca.project(ca.DM(r), f.sparsity_out(j))).nonzeros(), dtype=float)
                 for j, r in enumerate(res)] or [np.zeros(0)]))
        data[name], refs[name] = per_sample, per_ref
    driver = out / (c_path.stem + "_asan_driver.c")
    driver.write_text(_driver_source(h_path.name, funcs, data), encoding="utf-8")
    exe = build_program([driver, c_path], out_dir=out, name=c_path.stem + "_asan_driver",
                        include_dirs=[h_path.parent], sanitize=True, flags=flags,
                        optimize="-O1", compiler=compiler, timeout=timeout)
    stdout = run_program(exe, sanitized=True, timeout=timeout)
    values = np.array([float(v) for v in stdout.split()], dtype=float)
    report = {"executable": str(exe), "functions": {}}
    pos = 0
    for name in funcs:
        ref = np.concatenate(refs[name]) if refs[name] else np.zeros(0)
        got = values[pos:pos + ref.size]
        pos += ref.size
        if got.size != ref.size:
            raise CodegenError(f"{exe.name}: expected {ref.size} output values for {name}, "
                               f"found {got.size}")
        report["functions"][name] = _compare(got, ref)[1]
    if pos != values.size:
        raise CodegenError(f"{exe.name}: expected {pos} output values, found {values.size}")
    report["max_rel_error"] = max(report["functions"].values(), default=0.0)
    report["passed"] = report["max_rel_error"] <= rtol
    if not report["passed"]:
        raise NumericalFailure("codegen_mismatch", f"sanitized C driver differs from the "
                               f"in-memory functions by {report['max_rel_error']:.3g} > "
                               f"rtol = {rtol:g}", where="sanitizer_check")
    return report

