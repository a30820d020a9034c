"""Generic open-loop optimal control by direct multiple shooting (not WMR-specific).

This module holds the optimal control problem (OCP): its settings, the NLP built once and
solved for many initial states, the horizon-doubling convergence check and a linear test
system.  The receding-horizon controller built on it is in :mod:`wmr_symbolic.engines.rhc`.

Problem
-------
For dynamics ``xdot = F(x, u, w)`` (a :class:`casadi.Function` with inputs ``"x"``, ``"u"`` and
optionally ``"w"``, see :mod:`wmr_symbolic.engines.lqr`) and a horizon ``T`` split into ``N`` intervals
of length ``h = T / N``, the discrete optimal control problem is

    min_{x_0..x_N, u_0..u_{N-1}}   J = sum_k q_k(x_k, u_k, w_k) + x_N^T P x_N
    s.t.  x_0 = x0,   x_{k+1} = Phi(x_k, u_k, w_k),   u_lb <= u_k <= u_ub,   x_lb <= x_k <= x_ub
                                                                              (k >= 1)

where ``u_k`` and ``w_k`` are held constant on interval ``k`` (zero-order hold), ``Phi`` is
``substeps`` classical RK4 steps of the dynamics over ``h`` and ``q_k`` is the running cost
``int_{kh}^{(k+1)h} x^T Q x + u^T R u dt`` integrated **with the same RK4 steps** (as an extra
quadrature state).  Hence ``J*`` is the integrated running cost (paper eq. (10)) of the
piecewise-constant optimal control, plus the terminal cost.  For a linear-quadratic problem with
the CARE solution as ``P``, ``J*`` is an upper bound of ``x0^T P x0`` that tends to it as
``h -> 0`` (only the zero-order-hold restriction and the RK4 error separate them).

Solvers: ``"ipopt"`` (default), ``"sqpmethod"`` with the ``"qrqp"`` QP solver and, if this
CasADi build has it (:data:`AVAILABLE_SOLVERS`), ``"fatrop"`` with automatic structure detection.
Solver printing is suppressed unless ``verbose=True``.

Compiling the NLP
-----------------
``NMPCSettings(jit=True)`` compiles the NLP functions the solver evaluates (objective,
constraints, gradient, constraint Jacobian, Hessian of the Lagrangian) to C with the system
compiler and loads them from the library (:func:`compiled_library`); a missing or failing
compiler raises :class:`wmr_symbolic.engines.codegen.CompileError`, never a silent fallback to
the virtual machine.  (CasADi's own ``nlpsol`` option ``jit`` is not used: in CasADi 3.8.2 it
writes the generated C into the working directory, leaves it there and warns at exit.)

Measured (:data:`JIT_MEASUREMENT`) on a 6-state, 2-control nonlinear toy with 2 RK4 substeps
(the size of the project's ``J*`` problem at ``N = 300``, and of its receding horizon at
``N = 20``), IPOPT, cold start, 2 cores, gcc:

=====================  ===================  ===================
setting                N = 300 build/solve  N = 20 build/solve
=====================  ===================  ===================
expand=False           0.22 s / 101 ms      0.02 s / 7.7 ms
expand=True (default)  2.2 s / 89 ms        0.14 s / 8.3 ms
expand=True, jit       > 600 s (stopped)    44 s / 3.4 ms
expand=False, jit      69 s / 27 ms         3.9 s / 3.0 ms
=====================  ===================  ===================

The expanded SX graph is straight-line code without shared subexpressions and compiles very
slowly; the MX graph calls the interval Function and its derivatives, so its C is small and
also the fastest.  With ``-O1`` instead of ``-O2`` the ``N = 300`` build takes about half as
long for the same solve time.  Compiling the whole NLP pays only after hundreds of solves of
the same NLP, so the defaults stay ``expand=True``, ``jit=False``; use ``jit=True`` with
``expand=False``.

Compiling the interval only
---------------------------
``NMPCSettings(compile_interval=True)`` (with ``expand=False``) compiles just the shooting
interval and the derivatives IPOPT's exact Hessian needs (:func:`compiled_interval`) and calls
them from the MX graph of the NLP.  The interval is written as an MX graph of calls to one SX
stage function with the interval length ``h`` as an input (:func:`interval_with_length`), so
its C is small (0.9 MB for the WMR model, against 2.7 MB for the SX derivatives of the whole
interval, whose register allocation takes gcc -O1 38 s) and one library serves every ``N``
and ``h`` of a model.  Measured on the WMR ``J*`` problem (6 states, 2 controls, N = 300,
2 substeps, 5 IPOPT iterations, 2 cores): 0.18 s per solve against 1.27 s in the virtual
machine, for 5 s of compilation once per prediction model (-O0: 1.8 s to compile, 0.48 s per
solve); the same optimum to 1e-16 relative.  ``J*`` uses it
(:class:`wmr_symbolic.studies.benchmark_problem.OptimalCostSolver`): a ``wmr compare`` solves
it about twenty times per model.

Strict bounds
-------------
IPOPT keeps its iterates strictly inside the *variable* bounds, but of bounds relaxed by
``bound_relax_factor`` (default ``1e-8`` relative), so a trial point can lie slightly outside
``x_lb``/``x_ub``.  ``NMPCSettings(strict_bounds=True)`` sets ``bound_relax_factor = 0`` and
``honor_original_bounds = yes``, and projects the initial guess onto the bounds before the
solve, so that no point at which IPOPT evaluates the model violates ``x_lb``/``x_ub`` at the
nodes ``x_1..x_N`` (``x_0`` is the measured state, fixed by a linear equality that every
IPOPT iterate satisfies because the initial guess does).  Use it to keep the model away from
a singularity that a state bound excludes.  The RK4 *stage* states inside an interval are not
bounded: with a margin in the bound and a short interval they stay inside in practice, but the
bound does not guarantee it.  ``sqpmethod`` keeps bounds by construction (its QP bounds the
step); ``fatrop`` is rejected with ``strict_bounds``.
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real, check_spd
from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.lqr import (
    Dynamics,
    _eval_dyn,
    check_dynamics,
    dynamics_function,
)

__all__ = ["AVAILABLE_SOLVERS", "NMPCSettings", "OptimalControlResult", "MultipleShootingOCP",
           "StepRecord", "rk4_quadrature", "solve_open_loop", "ConvergedCostResult",
           "converged_cost", "example_lq_system", "compiled_library", "compile_function",
           "compiled_interval", "interval_with_length", "INTERVAL_FLAGS", "JIT_MEASUREMENT"]

AVAILABLE_SOLVERS: tuple[str, ...] = tuple(
    s for s in ("ipopt", "sqpmethod", "fatrop") if ca.has_nlpsol(s))
"""NLP solvers usable as ``NMPCSettings.solver`` in this CasADi build."""

#: Build and solve times [s] of :class:`MultipleShootingOCP` with IPOPT on a 6-state, 2-control
#: nonlinear toy (intervals of 0.1 s, 2 RK4 substeps), cold start, 2 cores, CasADi 3.8.2,
#: gcc -O2; build includes compiling, solve is the median of 3 solves (5 IPOPT iterations).
#: ``None``: the compilation was stopped after 600 s.  See the module docstring.
JIT_MEASUREMENT: dict = {
    300: {"expand=False": {"build_s": 0.22, "solve_s": 0.101},
          "expand=True": {"build_s": 2.2, "solve_s": 0.089},
          "expand=True, jit": None,
          "expand=False, jit": {"build_s": 68.8, "solve_s": 0.027}},
    20: {"expand=False": {"build_s": 0.019, "solve_s": 0.0077},
         "expand=True": {"build_s": 0.135, "solve_s": 0.0083},
         "expand=True, jit": {"build_s": 43.8, "solve_s": 0.0034},
         "expand=False, jit": {"build_s": 3.9, "solve_s": 0.0030}},
}


def _run_compiler(cmd, *, what: str, timeout: float):
    """Run the compiler (:func:`wmr_symbolic.engines.codegen.run_tool`: its own process group,
    so that a timeout also stops ``cc1``); a nonzero exit is a ``CompileError``."""
    from wmr_symbolic.engines.codegen import CompileError, run_tool
    r = run_tool(cmd, what=what, timeout=timeout)
    if r.returncode != 0:
        raise CompileError(f"{what}: the C compiler returned {r.returncode}", command=cmd,
                           returncode=r.returncode, stderr=r.stderr)


def _compile_shared(c_file: str, lib: str, *, compiler: str, flags, timeout: float) -> None:
    """Compile ``c_file`` into the shared library ``lib`` (``-fPIC -shared ... -lm``)."""
    _run_compiler([compiler, *flags, "-fPIC", "-shared", c_file, "-o", lib, "-lm"],
                  what=f"compiling {os.path.basename(c_file)}", timeout=timeout)


@contextlib.contextmanager
def compiled_library(functions, *, name: str, compiler: str = "cc", flags=("-O2",),
                     timeout: float = 600.0):
    """Generate C for CasADi Functions and compile it into a shared library (context manager).

    The C file and the library are written to a private temporary folder that is removed when
    the ``with`` block ends (load the library inside it: a loaded library stays usable after its
    file is removed).  Nothing is written to the working directory.  This is used instead of
    CasADi's ``jit`` option, which in CasADi 3.8.2 leaves the generated C of an ``nlpsol`` in
    the working directory and warns when it fails to remove it.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Functions to generate (their names become the exported symbols).
    name : str
        Stem of the C file and of the library (a C identifier).
    compiler : str
        The C compiler command.
    flags : sequence of str
        Compiler flags besides ``-fPIC -shared``.
    timeout : float
        Seconds before the compiler (with its subprocesses) is stopped.

    Yields
    ------
    str
        Path of the shared library.

    Raises
    ------
    wmr_symbolic.engines.codegen.CompileError
        The compiler is missing or failed (its stderr is in the message); there is no fallback.
    """
    folder = tempfile.mkdtemp(prefix=f"{name}_")
    try:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        c_file = gen.generate(folder + os.sep)
        lib = os.path.join(folder, f"{name}.so")
        _compile_shared(c_file, lib, compiler=compiler, flags=flags, timeout=timeout)
        yield lib
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def compile_function(f: ca.Function, *, name: str | None = None,
                     flags=("-O2",), cache=None, compiler: str = "cc") -> ca.Function:
    """Compile one CasADi Function to C and return the loaded compiled Function.

    Parameters
    ----------
    f : casadi.Function
        The Function; the compiled one has the same name, I/O names and sparsity.
    name : str, optional
        Stem of the library (default ``f.name()``).
    flags : sequence of str
        Compiler flags (default ``-O2``).
    cache : wmr_symbolic.core.cache.ResultCache, optional
        Keep the library in ``<cache folder>/lib``, named by the SHA-256 of the generated C, the
        flags, the compiler and its version, and load it from there when the same function is
        compiled again (a design loop recompiles the same closed loops every run); without it
        the library lives in a temporary folder, removed at once, and the loaded Function is
        reused when the same C is compiled again in this process.
    compiler : str
        The C compiler command.

    Returns
    -------
    casadi.Function
        ``casadi.external`` of the compiled code.

    Raises
    ------
    wmr_symbolic.engines.codegen.CompileError
        No working C compiler.
    """
    return _external([f], stem=name or f.name(), flags=tuple(flags), cache=cache,
                     compiler=compiler)


_LOADED = collections.OrderedDict()  # library key -> Function from a temporary library
_LOADED_MAX = 64
_COMPILED: dict = {}  # library key -> path of a library compiled into a cache folder


def _source(functions, stem: str) -> str:
    gen = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    return gen.dump()


def _library_key(src: str, flags, compiler: str) -> str:
    """SHA-256 of what a compiled library depends on: its C, the flags, the compiler and its
    version, and the CasADi version."""
    import hashlib
    import json
    return hashlib.sha256(json.dumps([src, list(flags), compiler, _compiler_version(compiler),
                                      ca.__version__]).encode()).hexdigest()


def _external(functions, *, stem: str, flags: tuple, cache, compiler: str) -> ca.Function:
    """``casadi.external`` of ``functions[0]`` from a compiled library of ``functions``.

    With a ``cache`` the library is kept in ``<cache folder>/lib``; without one, in the folder
    of ``$WMR_BUILD_CACHE`` (:func:`wmr_symbolic.core.cache.build_cache_from_environment`) if
    that is set, else it is compiled in a temporary folder (:func:`_cached_library`).  With
    both a ``cache`` and ``$WMR_BUILD_CACHE``, the library is compiled once into the latter and
    copied into the former.  Either way one process compiles the same C once: libraries are
    remembered by :func:`_library_key`, so building the same function again (another horizon
    of an RTI, the same closed loop for another cache folder) loads or copies the library
    compiled first.  A missing compiler is an error even then."""
    if shutil.which(compiler) is None:  # the same error as a compilation would raise
        _run_compiler([compiler, "--version"], what=f"compiling {stem}.c", timeout=60.0)
    from wmr_symbolic.core.cache import build_caches
    caches = build_caches(cache)
    if caches:
        return ca.external(functions[0].name(), _cached_library(
            functions, stem=stem, flags=flags, compiler=compiler,
            folder=caches[0].folder / "lib",
            shared=caches[1].folder / "lib" if len(caches) > 1 else None))
    key = _library_key(_source(functions, stem), flags, compiler)
    if key in _LOADED:
        _LOADED.move_to_end(key)
    else:
        if key in _COMPILED and os.path.isfile(_COMPILED[key]):
            _LOADED[key] = ca.external(functions[0].name(), _COMPILED[key])
        else:
            with compiled_library(functions, name=stem, flags=flags, compiler=compiler) as lib:
                _LOADED[key] = ca.external(functions[0].name(), lib)
        if len(_LOADED) > _LOADED_MAX:  # a long sweep of distinct loops keeps only the latest
            _LOADED.popitem(last=False)
    return _LOADED[key]


def _compiler_version(compiler: str) -> str:
    if compiler not in _COMPILER_VERSIONS:
        from wmr_symbolic.engines.codegen import run_tool
        r = run_tool([compiler, "--version"], what=f"asking {compiler} its version", timeout=60)
        _COMPILER_VERSIONS[compiler] = r.stdout.strip()
    return _COMPILER_VERSIONS[compiler]


_COMPILER_VERSIONS: dict = {}


def _cached_library(functions, *, stem: str, flags: tuple, compiler: str, folder,
                    shared=None) -> str:
    """Path of the library of ``functions`` in ``folder``, compiled first if it is not there yet
    (or copied, if this process compiled the same library into another folder, or if it is in
    the folder ``shared``, where it is compiled first when missing there too).

    The library is compiled in a private folder beside it and renamed into place, so that a
    parallel process never loads a partial file.  Where the platform has ``fcntl``, a lock file
    beside it makes a second process that asks for the same library wait for the first one's
    compilation instead of repeating it (without the lock both compile the same bytes)."""
    src = _source(functions, stem)
    return _library_in(folder, src=src, key=_library_key(src, flags, compiler), stem=stem,
                       flags=flags, compiler=compiler, shared=shared)


def _library_in(folder, *, src: str, key: str, stem: str, flags: tuple, compiler: str,
                shared=None) -> str:
    from pathlib import Path
    folder = Path(folder)
    lib = folder / f"{stem}_{key[:40]}.so"
    if lib.is_file():
        _COMPILED.setdefault(key, str(lib))
        return str(lib)
    if shared is not None:
        _COMPILED[key] = _library_in(shared, src=src, key=key, stem=stem, flags=flags,
                                     compiler=compiler)
    from wmr_symbolic.core.cache import exclusive_lock
    with exclusive_lock(folder / f".{lib.stem}.lock", what="a library"):
        if not lib.is_file():  # not compiled by another process meanwhile
            _compile_into(lib, src, key, stem=stem, flags=flags, compiler=compiler)
    _COMPILED[key] = str(lib)
    return str(lib)


def _compile_into(lib, src: str, key: str, *, stem: str, flags: tuple, compiler: str) -> None:
    tmp = tempfile.mkdtemp(prefix=f".{stem}_", dir=lib.parent)
    try:
        out = os.path.join(tmp, f"{stem}.so")
        earlier = _COMPILED.get(key)
        if earlier is not None and os.path.isfile(earlier):  # compiled before, or shared
            shutil.copyfile(earlier, out)
        else:
            c_file = os.path.join(tmp, f"{stem}.c")
            with open(c_file, "w", encoding="utf-8") as fh:
                fh.write(src)
            _compile_shared(c_file, out, compiler=compiler, flags=flags, timeout=600.0)
        os.replace(out, lib)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _bounds_tuple(value, name):
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"{name}: expected a sequence of numbers, found {type(value).__name__}") from exc
    if np.any(np.isnan(arr)):
        raise ParameterError(f"{name}: expected numbers or +-inf, found NaN")
    return tuple(float(v) for v in arr)


def _validate_bounds(obj) -> None:
    """Normalise and check ``u_lb, u_ub, x_lb, x_ub`` of a frozen settings object in place."""
    for nm in ("u_lb", "u_ub", "x_lb", "x_ub"):
        object.__setattr__(obj, nm, _bounds_tuple(getattr(obj, nm), nm))
    for lo, hi in (("u_lb", "u_ub"), ("x_lb", "x_ub")):
        a, b = getattr(obj, lo), getattr(obj, hi)
        if a is not None and b is not None:
            if len(a) != len(b):
                raise ShapeError(f"{lo}, {hi}: expected equal lengths, found {len(a)} and {len(b)}")
            if any(x > y for x, y in zip(a, b)):
                raise ParameterError(f"{lo}, {hi}: expected {lo} <= {hi}, found {a} and {b}")


def _check_bound_lengths(settings, n: int, m: int) -> None:
    for nm, length in (("u_lb", m), ("u_ub", m), ("x_lb", n), ("x_ub", n)):
        val = getattr(settings, nm)
        if val is not None and len(val) != length:
            raise ShapeError(f"settings.{nm}: expected length {length}, found {len(val)}")


@dataclass(frozen=True, kw_only=True)
class NMPCSettings:
    """Discretisation and solver settings (validated at construction).

    Attributes
    ----------
    horizon : float
        Prediction horizon ``T`` [s], > 0.
    intervals : int
        Number of shooting intervals ``N`` >= 1 (interval length ``h = T / N``).
    substeps : int
        RK4 steps per shooting interval (>= 1).
    solver : str
        ``"ipopt"``, ``"sqpmethod"`` (with ``qrqp``) or ``"fatrop"`` (if available).
    max_iter : int
        Maximum solver iterations.
    tol : float
        Solver optimality/feasibility tolerance (IPOPT ``tol``; sqpmethod ``tol_pr``/``tol_du``;
        fatrop ``tol``).
    u_lb, u_ub : tuple of float, optional
        Control bounds, length ``m`` (``+-inf`` allowed).
    x_lb, x_ub : tuple of float, optional
        State bounds on ``x_1..x_N`` (not on the measured ``x_0``), length ``n``.
    sqp_convexify : str or None
        sqpmethod ``convexify_strategy`` (``"regularize"``, ``"eigen-reflect"``,
        ``"eigen-clip"``) for problems whose exact Lagrangian Hessian is indefinite (``qrqp``
        needs a convex QP); None (default) uses the exact Hessian unchanged.
    warm_start_duals : bool
        In :class:`wmr_symbolic.engines.rhc.RecedingHorizonNMPC`, also pass the shifted
        multipliers (IPOPT: ``warm_start_init_point``).
    expand : bool
        Build the NLP as one SX graph (default; fastest solves, best for receding horizon).
        False keeps an MX graph of interval-Function calls: ~4x faster to build for long
        horizons (e.g. N = 400), ~2x slower per solve.  MX-only dynamics fall back to MX.
    jit : bool
        Compile the NLP functions to C (objective, constraints, their derivatives, the
        Hessian of the Lagrangian; ``cc -O2``) and let the solver load them from the library
        (:func:`compiled_library`); default False.  Use it with ``expand=False``: 2.5-4x
        faster solves for seconds to a minute of compilation (expanded graphs compile for
        minutes; see :data:`JIT_MEASUREMENT`).  ``ipopt`` and ``sqpmethod`` only.  A missing
        compiler raises :class:`wmr_symbolic.engines.codegen.CompileError`.
    compile_interval : bool
        Evaluate the shooting interval and its derivatives from compiled C
        (:func:`compiled_interval`) inside the MX graph of the NLP: ~9x faster IPOPT solves of
        the ``J*`` problem (N = 300) for ~5 s of compilation, once per model and process (or
        once per cache folder, with ``build_cache``).  Needs ``expand=False`` and ``ipopt``
        or ``sqpmethod``; default False.
    strict_bounds : bool
        Never evaluate the model outside ``x_lb``/``x_ub`` at the nodes (IPOPT
        ``bound_relax_factor = 0``, ``honor_original_bounds = yes``; the initial guess is
        projected onto the bounds).  Not available with ``fatrop``.  Default False (IPOPT's
        default relaxation of 1e-8).
    verbose : bool
        Let the solver print.
    """

    horizon: float
    intervals: int
    substeps: int = 4
    solver: str = "ipopt"
    max_iter: int = 200
    tol: float = 1e-9
    u_lb: tuple | None = None
    u_ub: tuple | None = None
    x_lb: tuple | None = None
    x_ub: tuple | None = None
    sqp_convexify: str | None = None
    warm_start_duals: bool = True
    expand: bool = True
    jit: bool = False
    compile_interval: bool = False
    strict_bounds: bool = False
    verbose: bool = False

    def __post_init__(self):
        check_real(self.horizon, "horizon", positive=True)
        for nm in ("intervals", "substeps", "max_iter"):
            if check_real(getattr(self, nm), nm, positive=True, integer=True) < 1:
                raise ParameterError(f"{nm}: expected an integer >= 1, found {getattr(self, nm)!r}")
            object.__setattr__(self, nm, int(getattr(self, nm)))
        check_real(self.tol, "tol", positive=True)
        if not isinstance(self.solver, str) or self.solver not in AVAILABLE_SOLVERS:
            raise ParameterError(f"solver: expected one of {AVAILABLE_SOLVERS}, found {self.solver!r}")
        _validate_bounds(self)
        if self.sqp_convexify not in (None, "regularize", "eigen-reflect", "eigen-clip"):
            raise ParameterError("sqp_convexify: expected None, 'regularize', 'eigen-reflect' or "
                                 f"'eigen-clip', found {self.sqp_convexify!r}")
        for nm in ("warm_start_duals", "expand", "jit", "compile_interval", "strict_bounds",
                   "verbose"):
            if not isinstance(getattr(self, nm), bool):
                raise WMRTypeError(f"{nm}: expected a bool, found {getattr(self, nm)!r}")
        if self.jit and self.solver == "fatrop":
            raise ParameterError("jit: expected solver 'ipopt' or 'sqpmethod' (fatrop detects its "
                                 "structure from the symbolic NLP), found solver 'fatrop'")
        if self.compile_interval and (self.expand or self.solver == "fatrop"):
            raise ParameterError("compile_interval: expected expand=False and solver 'ipopt' or "
                                 "'sqpmethod' (the compiled interval is called from the MX graph "
                                 f"of the NLP), found expand={self.expand}, solver "
                                 f"{self.solver!r}")
        if self.strict_bounds and self.solver == "fatrop":
            raise ParameterError("strict_bounds: expected solver 'ipopt' or 'sqpmethod' (fatrop "
                                 "relaxes bounds), found solver 'fatrop'")

    @property
    def dt(self) -> float:
        """Shooting interval length ``h = T / N`` [s]."""
        return self.horizon / self.intervals


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, kw_only=True, eq=False)
class OptimalControlResult:
    """Solution of one discrete optimal control problem (arrays are read-only).

    Attributes
    ----------
    cost : float
        ``J*`` = RK4-integrated running cost over ``[0, T]`` + terminal cost (cost units).
    running_cost, terminal_cost : float
        The two parts of ``cost``.
    t : numpy.ndarray, shape (N+1,)
        Node times [s] (relative to the start of the horizon).
    x : numpy.ndarray, shape (N+1, n)
        State at the nodes.
    u : numpy.ndarray, shape (N, m)
        Piecewise-constant control on each interval.
    status : str
        Solver return status (e.g. ``"Solve_Succeeded"``).
    success : bool
        Whether the solver reports success.  Never use a result with ``success=False`` as an
        optimum.
    iterations : int
        Solver iterations.
    solve_time : float
        Wall-clock time of the solver call [s].
    solver : str
        NLP solver name.
    max_gap : float
        Largest absolute equality-constraint violation (initial condition and continuity).
    """

    cost: float
    running_cost: float
    terminal_cost: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    status: str
    success: bool
    iterations: int
    solve_time: float
    solver: str
    max_gap: float


@dataclass(frozen=True, kw_only=True)
class StepRecord:
    """Solver record of one controller step (receding horizon or real-time iteration).

    Shared by :class:`wmr_symbolic.engines.rhc.RecedingHorizonNMPC` and
    :class:`wmr_symbolic.engines.rti.RealTimeNMPC` (also importable from
    :mod:`wmr_symbolic.engines.rhc`).

    Attributes
    ----------
    status : str
        Solver status (IPOPT's ``return_status``; for the RTI ``"qp_solved"`` or the QP
        solver's failure).
    success : bool
    iterations : int
        NLP solver iterations (receding horizon) or SQP iterations, i.e. QPs solved (RTI).
    solve_time : float or None
        Wall-clock time of the step's solver work [s]: the NLP solver call, or for the RTI the
        preparation (linearisation) plus the feedback (QP) of the sample (None if the solver
        raised).
    cost : float or None
        Predicted ``J`` from the current state (None if the solver raised); for the RTI the
        Gauss-Newton model of ``J`` at the new iterate (exact for linear dynamics).
    warm_started : bool
    prepare_time, feedback_time : float or None
        RTI only: the two parts of ``solve_time`` [s] (None for the receding horizon).
    """

    status: str
    success: bool
    iterations: int
    solve_time: float | None
    cost: float | None
    warm_started: bool
    prepare_time: float | None = None
    feedback_time: float | None = None


def _as_weights(Q, R, P_terminal, nx, nu):
    Q = check_spd(Q, "Q", nx)
    R = check_spd(R, "R", nu)
    if P_terminal is None:
        P = np.zeros((nx, nx))
    else:
        P = as_array(P_terminal, "P_terminal", (nx, nx))
        if not np.allclose(P, P.T, atol=1e-10 * max(1.0, np.abs(P).max())):
            raise WMRInputError("P_terminal: expected a symmetric matrix, found max |P - P^T| = "
                                f"{np.abs(P - P.T).max():.3g}")
        if np.linalg.eigvalsh(0.5 * (P + P.T)).min() < -1e-12 * max(1.0, np.abs(P).max()):
            raise WMRInputError("P_terminal: expected a positive semidefinite matrix, found "
                                f"smallest eigenvalue {np.linalg.eigvalsh(0.5 * (P + P.T)).min():.6g}")
    return 0.5 * (Q + Q.T), 0.5 * (R + R.T), 0.5 * (P + P.T)


def _symbol_type(dyn: Dynamics):
    """``casadi.SX`` if ``F`` can be called with SX symbols, else ``casadi.MX`` (MX-only
    dynamics, e.g. a LAPACK solve)."""
    try:
        _eval_dyn(dyn, ca.SX.sym("x", dyn.nx), ca.SX.sym("u", dyn.nu), ca.SX.sym("w", dyn.nw))
    except RuntimeError:
        return ca.MX
    return ca.SX


def _interval_function(dyn: Dynamics, Q, R, dt, substeps) -> ca.Function:
    """``Phi(x, u, w) -> (xf, q)``: RK4 over one interval with the running-cost quadrature."""
    sym = _symbol_type(dyn)
    x, u, w = sym.sym("x", dyn.nx), sym.sym("u", dyn.nu), sym.sym("w", dyn.nw)

    def rhs(xx):
        return _eval_dyn(dyn, xx, u, w), ca.bilin(ca.DM(Q), xx, xx) + ca.bilin(ca.DM(R), u, u)

    xf, q = rk4_quadrature(rhs, x, dt=dt, substeps=substeps)
    return ca.Function("interval", [x, u, w], [xf, q], ["x", "u", "w"], ["xf", "q"])


#: Compiler flags of :func:`compiled_interval` (-O1: as fast as -O2 here, compiles sooner).
INTERVAL_FLAGS: tuple = ("-O1",)


def interval_with_length(dyn: Dynamics, Q, R, substeps) -> ca.Function:
    """``Phi(x, u, w, h) -> (xf, q)``: the shooting interval with its length ``h`` as an input.

    The same arithmetic as the interval of :class:`MultipleShootingOCP` (``substeps`` RK4
    steps of :func:`rk4_quadrature`), written as an MX graph of calls to one SX function
    ``stage(x, u, w) -> (xdot, l)``.  Its derivatives are then graphs of calls to the small
    derivatives of ``stage``, whose C compiles in seconds (the SX Hessian of the whole
    interval is ~90,000 straight-line operations, whose register allocation takes gcc -O1 over
    half a minute).
    """
    sym = _symbol_type(dyn)  # MX-only dynamics give an MX stage
    x, u, w = sym.sym("x", dyn.nx), sym.sym("u", dyn.nu), sym.sym("w", dyn.nw)
    stage = ca.Function("stage", [x, u, w],
                        [_eval_dyn(dyn, x, u, w),
                         ca.bilin(ca.DM(Q), x, x) + ca.bilin(ca.DM(R), u, u)],
                        ["x", "u", "w"], ["xdot", "l"])
    X, U, W = ca.MX.sym("x", dyn.nx), ca.MX.sym("u", dyn.nu), ca.MX.sym("w", dyn.nw)
    h = ca.MX.sym("h")
    xf, q = rk4_quadrature(lambda xx: stage(xx, U, W), X, dt=h, substeps=substeps)
    return ca.Function("wmr_ms_interval", [X, U, W, h], [xf, q], ["x", "u", "w", "h"],
                       ["xf", "q"])


def compiled_interval(dyn: Dynamics, Q, R, *, dt: float, substeps: int, cache=None,
                      compiler: str = "cc") -> ca.Function:
    """The shooting interval ``(x, u, w) -> (xf, q)`` evaluated from compiled C, with the
    derivatives an NLP solver asks for.

    :func:`interval_with_length` and the derivatives that IPOPT's exact Hessian needs (its
    Jacobian, its reverse derivative and the Jacobian of that) are generated as C, compiled
    (:data:`INTERVAL_FLAGS`) into one library and loaded with ``casadi.external``, which finds
    the derivatives by CasADi's naming convention (``jac_``, ``adj1_``).  The interval length
    is an input, so one library serves every ``N`` and ``h`` of a model.  The values are those
    of the virtual-machine interval (the same operations in the same order; compiled without
    ``-ffast-math``, so they agree bit for bit on x86-64).

    Parameters
    ----------
    dyn : wmr_symbolic.engines.lqr.Dynamics
    Q, R : numpy.ndarray
        Running weights.
    dt : float
        Interval length [s].
    substeps : int
        RK4 steps per interval.
    cache : wmr_symbolic.core.cache.ResultCache, optional
        Keep the library in ``<cache folder>/lib`` (named by the SHA-256 of its C, the flags
        and the compiler) and load it from there the next time; without one it is compiled in
        a temporary folder, once per process (memoised by its C source).
    compiler : str

    Returns
    -------
    casadi.Function
        ``interval(x, u, w) -> (xf, q)``, an MX Function calling the library.

    Raises
    ------
    wmr_symbolic.engines.codegen.CompileError
        No working C compiler (there is no fallback to the virtual machine).
    """
    phi = interval_with_length(dyn, Q, R, substeps)
    adj = phi.reverse(1)
    ext = _external([phi, phi.jacobian(), adj, adj.jacobian()], stem="wmr_ms_interval",
                    flags=INTERVAL_FLAGS, cache=cache, compiler=compiler)
    x, u, w = ca.MX.sym("x", dyn.nx), ca.MX.sym("u", dyn.nu), ca.MX.sym("w", dyn.nw)
    xf, q = ext(x, u, w, float(dt))
    return ca.Function("interval", [x, u, w], [xf, q], ["x", "u", "w"], ["xf", "q"])


def rk4_quadrature(rhs, x, *, dt, substeps):
    """``substeps`` RK4 steps over ``dt`` of a state and its running-cost integral.

    Parameters
    ----------
    rhs : callable
        ``rhs(x) -> (xdot, l)``: state derivative and running cost (CasADi expressions).
    x : casadi.SX or casadi.MX
        Initial state of the interval.
    dt : float
        Interval length [s].
    substeps : int
        Number of RK4 steps.

    Returns
    -------
    (xf, q)
        State at the end of the interval and the integral of ``l`` over it.
    """
    h = dt / substeps
    xf, q = x, 0
    for _ in range(substeps):
        k1, l1 = rhs(xf)
        k2, l2 = rhs(xf + h / 2 * k1)
        k3, l3 = rhs(xf + h / 2 * k2)
        k4, l4 = rhs(xf + h * k3)
        xf = xf + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q = q + h / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
    return xf, q


def _check_w_traj(dyn: Dynamics, w, N) -> np.ndarray:
    """Return ``w`` as (N, nw): accepts None, (nw,) (constant) or (N, nw) (per interval)."""
    if not dyn.has_w:
        if w is not None and np.size(w) != 0:
            raise ShapeError(f"w: F has no 'w' input, expected None or empty, found size {np.size(w)}")
        return np.zeros((N, 0))
    if w is None:
        raise ShapeError(f"w: F has a 'w' input of size {dyn.nw}, expected its values (shape "
                         f"({dyn.nw},) or ({N}, {dyn.nw})), found None")
    try:
        arr = np.array(w, dtype=float)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"w: expected a numeric array, found {type(w).__name__}") from exc
    if arr.ndim == 2 and arr.shape == (N, dyn.nw):
        return as_array(arr, "w", (N, dyn.nw))
    if arr.ndim == 1 or (arr.ndim == 2 and 1 in arr.shape and arr.size == dyn.nw):
        return np.tile(as_array(arr, "w", (dyn.nw,)), (N, 1))
    raise ShapeError(f"w: expected shape ({dyn.nw},) or ({N}, {dyn.nw}), found {arr.shape}")


def decision_bounds(settings, *, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the decision vector ``z = [x_0, u_0, ..., u_{N-1}, x_N]``.

    ``settings.x_lb``/``x_ub`` on ``x_1..x_N`` (not on the measured ``x_0``) and
    ``settings.u_lb``/``u_ub`` on ``u_0..u_{N-1}``; ``+-inf`` where not given.  Shared by
    :class:`MultipleShootingOCP` and :class:`wmr_symbolic.engines.rti.RealTimeNMPC`.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``lb``, ``ub``, shape (N (nx + nu) + nx,).
    """
    N = settings.intervals
    nz = N * (nx + nu) + nx
    lb, ub = np.full(nz, -np.inf), np.full(nz, np.inf)
    for k in range(N + 1):
        i = k * (nx + nu)
        if k >= 1:
            if settings.x_lb is not None:
                lb[i:i + nx] = settings.x_lb
            if settings.x_ub is not None:
                ub[i:i + nx] = settings.x_ub
        if k < N:
            if settings.u_lb is not None:
                lb[i + nx:i + nx + nu] = settings.u_lb
            if settings.u_ub is not None:
                ub[i + nx:i + nx + nu] = settings.u_ub
    return lb, ub


class MultipleShootingOCP:
    """A multiple-shooting NLP built once and solved for many ``(x0, w)``.

    Decision vector ``z = [x_0, u_0, x_1, u_1, ..., u_{N-1}, x_N]``; constraints
    ``g = [x_0 - x0, x_1 - Phi(x_0, u_0, w_0), ...]`` (all equalities); parameters
    ``p = [x0, w_0, ..., w_{N-1}]``.

    Parameters
    ----------
    F : casadi.Function
        Dynamics ``(x, u[, w]) -> xdot``.
    Q : array_like, shape (n, n)
        Running state weight (SPD).
    R : array_like, shape (m, m)
        Running control weight (SPD).
    settings : NMPCSettings
    P_terminal : array_like, shape (n, n), optional
        Terminal weight (symmetric PSD), e.g. ``lqr(...).P``; zero if omitted.
    warm_start : bool
        Configure the solver for warm starts from given multipliers (IPOPT
        ``warm_start_init_point``, if ``settings.warm_start_duals``).
    build_cache : wmr_symbolic.core.cache.ResultCache, optional
        With ``settings.compile_interval``: where the compiled interval is kept and found
        again (:func:`compiled_interval`).
    """

    def __init__(self, *, F, Q, R, settings: NMPCSettings, P_terminal=None,
                 warm_start: bool = False, build_cache=None):
        from wmr_symbolic.core.cache import check_cache
        check_cache(build_cache, "build_cache")
        self._warm_start = bool(warm_start)
        if not isinstance(settings, NMPCSettings):
            raise WMRTypeError(f"settings: expected NMPCSettings, found {type(settings).__name__}")
        self.dyn = check_dynamics(F)
        self.settings = settings
        n, m = self.dyn.nx, self.dyn.nu
        self.Q, self.R, self.P = _as_weights(Q, R, P_terminal, n, m)
        _check_bound_lengths(settings, n, m)
        if settings.compile_interval:
            self.interval = compiled_interval(self.dyn, self.Q, self.R, dt=settings.dt,
                                              substeps=settings.substeps, cache=build_cache)
        else:
            self.interval = _interval_function(self.dyn, self.Q, self.R, settings.dt,
                                               settings.substeps)
        self._build()

    # -- construction --------------------------------------------------------------------------
    def _build(self):
        s, dyn = self.settings, self.dyn
        n, m, nw, N = dyn.nx, dyn.nu, dyn.nw, s.intervals
        self.nz = N * (n + m) + n
        sym = ca.SX if (s.expand and self.interval.is_a("SXFunction")) else ca.MX
        z = sym.sym("z", self.nz)
        p = sym.sym("p", n + N * nw)
        xN = z[N * (n + m):]
        if s.solver == "fatrop":  # fatrop's structure detection reads one call per interval
            xs = [z[k * (n + m): k * (n + m) + n] for k in range(N)] + [xN]
            us = [z[k * (n + m) + n: (k + 1) * (n + m)] for k in range(N)]
            ws = [p[n + k * nw: n + (k + 1) * nw] for k in range(N)]
            g, J = [xs[0] - p[:n]], 0
            for k in range(N):
                xf, q = self.interval(xs[k], us[k], ws[k])
                g.append(xs[k + 1] - xf)  # this sign is required by fatrop structure detection
                J = J + q
            g = ca.vertcat(*g)
        else:  # one mapped call: the same g and J, built and differentiated N times faster
            Z = ca.reshape(z[:N * (n + m)], n + m, N)  # column k = (x_k, u_k)
            XF, q = self.interval.map(N)(Z[:n, :], Z[n:, :], ca.reshape(p[n:], nw, N))
            g = ca.vertcat(z[:n] - p[:n], ca.vec(ca.horzcat(Z[:n, 1:], xN) - XF))
            J = ca.sum2(q)
        Jt = ca.bilin(ca.DM(self.P), xN, xN)
        nlp = {"x": z, "p": p, "f": J + Jt, "g": g}
        self.ng = n * (N + 1)
        self._cost_parts = ca.Function("cost_parts", [z, p], [J, Jt], ["z", "p"], ["running", "terminal"])
        opts = self._solver_options()
        if s.expand and sym is ca.MX:
            try:  # MX dynamics: expand to SX if possible, else keep the MX graph
                self.solver = ca.nlpsol("ocp", s.solver, nlp, dict(opts, expand=True))
                self._cost_parts = self._cost_parts.expand()
            except RuntimeError:
                self.solver = ca.nlpsol("ocp", s.solver, nlp, opts)
        else:
            self.solver = ca.nlpsol("ocp", s.solver, nlp, opts)
        if s.jit:
            self.solver = self._compiled_solver(opts)
        self._lbx, self._ubx = decision_bounds(s, nx=n, nu=m)

    def _compiled_solver(self, opts) -> ca.Function:
        """The same solver with the NLP functions (f, g, gradients, Jacobian, Hessian of the
        Lagrangian) generated as C, compiled (-O2) and loaded from the library."""
        funcs = [self.solver.oracle()] + [self.solver.get_function(nm)
                                          for nm in self.solver.get_function()]
        with compiled_library(funcs, name="wmr_nmpc_nlp") as lib:
            return ca.nlpsol("ocp", self.settings.solver, lib, opts)

    def _solver_options(self) -> dict:
        s = self.settings
        opts: dict = {"print_time": s.verbose, "error_on_fail": False}
        if s.solver == "ipopt":
            opts["ipopt"] = {"print_level": 5 if s.verbose else 0, "sb": "yes",
                             "max_iter": s.max_iter, "tol": s.tol,
                             "constr_viol_tol": s.tol, "acceptable_iter": 0}
            if s.strict_bounds:
                opts["ipopt"].update({"bound_relax_factor": 0.0, "honor_original_bounds": "yes"})
            if self._warm_start and s.warm_start_duals:
                opts["ipopt"].update({"warm_start_init_point": "yes",
                                      "warm_start_bound_push": 1e-6,
                                      "warm_start_mult_bound_push": 1e-6})
        elif s.solver == "sqpmethod":
            opts.update({"qpsol": "qrqp", "max_iter": s.max_iter, "tol_pr": s.tol, "tol_du": s.tol,
                         "print_header": s.verbose, "print_iteration": s.verbose,
                         "print_status": s.verbose,
                         "qpsol_options": {"print_iter": False, "print_header": False,
                                           "print_info": False, "error_on_fail": False}})
            if s.sqp_convexify is not None:
                opts["convexify_strategy"] = s.sqp_convexify
        elif s.solver == "fatrop":
            opts.update({"structure_detection": "auto", "equality": [True] * self.ng,
                         "fatrop": {"print_level": 5 if s.verbose else 0, "max_iter": s.max_iter,
                                    "tol": s.tol}})
        return opts

    # -- solving -------------------------------------------------------------------------------
    def pack(self, x, u) -> np.ndarray:
        """Pack node states (N+1, n) and controls (N, m) into the decision vector (nz,)."""
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        x = as_array(x, "initial x guess", (N + 1, n))
        u = as_array(u, "initial u guess", (N, m))
        return np.concatenate([np.concatenate([x[k], u[k]]) for k in range(N)] + [x[N]])

    def unpack(self, z) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`pack`: return ``x`` (N+1, n) and ``u`` (N, m)."""
        n, m, N = self.dyn.nx, self.dyn.nu, self.settings.intervals
        z = np.asarray(z, dtype=float).reshape(-1)
        x = np.stack([z[k * (n + m): k * (n + m) + n] for k in range(N + 1)])
        u = np.stack([z[k * (n + m) + n: (k + 1) * (n + m)] for k in range(N)])
        return x, u

    def solve(self, *, x0, w=None, z0=None, lam_g0=None, lam_x0=None,
              raise_on_failure: bool = True) -> tuple[OptimalControlResult, dict]:
        """Solve for initial state ``x0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state.
        w : array_like, shape (nw,) or (N, nw)
            Exogenous parameters, constant or per interval (zero-order hold).
            Required when ``F`` has a ``w`` input (no default: a ``ShapeError``
            otherwise); leave it out when it has none.
        z0 : array_like, shape (nz,), optional
            Primal initial guess (default: ``x0`` at every node, zero controls).
        lam_g0, lam_x0 : array_like, optional
            Multiplier initial guesses (used for warm starts).
        raise_on_failure : bool
            Raise :class:`NumericalFailure` (cause ``"solver_failed"``) if the solver does not
            report success; otherwise return the result with ``success=False``.

        Returns
        -------
        result : OptimalControlResult
        raw : dict
            ``{"z", "lam_g", "lam_x"}`` numpy arrays (for warm starting).
        """
        s, dyn = self.settings, self.dyn
        n, m, N = dyn.nx, dyn.nu, s.intervals
        x0 = as_array(x0, "x0", (n,))
        w_traj = _check_w_traj(dyn, w, N)
        p = np.concatenate([x0, w_traj.reshape(-1)])
        if z0 is None:
            z0 = self.pack(np.tile(x0, (N + 1, 1)), np.zeros((N, m)))
        else:
            z0 = as_array(z0, "z0", (self.nz,))
        if s.strict_bounds:  # the solver never evaluates the model outside the bounds
            z0 = np.clip(z0, self._lbx, self._ubx)
        args = {"x0": z0, "p": p, "lbx": self._lbx, "ubx": self._ubx, "lbg": 0.0, "ubg": 0.0}
        if lam_g0 is not None:
            args["lam_g0"] = as_array(lam_g0, "lam_g0", (self.ng,))
        if lam_x0 is not None:
            args["lam_x0"] = as_array(lam_x0, "lam_x0", (self.nz,))
        t_start = time.perf_counter()
        try:
            sol = self.solver(**args)
        except RuntimeError as exc:
            raise NumericalFailure("solver_failed", f"{s.solver} raised: {exc}", where="nmpc",
                                   state=x0) from exc
        solve_time = time.perf_counter() - t_start
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        success = bool(stats.get("success", False))
        if s.solver == "fatrop":  # fatrop reports an integer return code
            status = "Solve_Succeeded" if success else f"fatrop_return_code_{status}"
        iters = int(stats.get("iter_count", -1))
        z = np.array(sol["x"], dtype=float).reshape(-1)
        if not np.all(np.isfinite(z)):
            raise NumericalFailure("solver_failed", f"{s.solver} returned non-finite iterates "
                                   f"(status {status})", where="nmpc", state=x0)
        if not success and raise_on_failure:
            raise NumericalFailure("solver_failed", f"{s.solver} returned status {status!r} after "
                                   f"{iters} iterations", where="nmpc", state=x0)
        run, term = (float(v) for v in self._cost_parts(z, p))
        g = np.array(sol["g"], dtype=float).reshape(-1)
        xs, us = self.unpack(z)
        res = OptimalControlResult(
            cost=run + term, running_cost=run, terminal_cost=term,
            t=_readonly(np.linspace(0.0, s.horizon, N + 1)), x=_readonly(xs), u=_readonly(us),
            status=status, success=success, iterations=iters, solve_time=solve_time,
            solver=s.solver, max_gap=float(np.abs(g).max()))
        raw = {"z": z, "lam_g": np.array(sol["lam_g"], dtype=float).reshape(-1),
               "lam_x": np.array(sol["lam_x"], dtype=float).reshape(-1)}
        return res, raw


def solve_open_loop(*, F, x0, Q, R, settings: NMPCSettings, P_terminal=None, w=None,
                    raise_on_failure: bool = True) -> OptimalControlResult:
    """Solve one open-loop optimal control problem by multiple shooting.

    Parameters
    ----------
    F : casadi.Function
        Dynamics ``(x, u[, w]) -> xdot`` (see :mod:`wmr_symbolic.engines.lqr`).
    x0 : array_like, shape (n,)
        Initial state.
    Q : array_like, shape (n, n)
        Running state weight (SPD).
    R : array_like, shape (m, m)
        Running control weight (SPD).
    settings : NMPCSettings
        Horizon ``T`` [s], intervals ``N``, RK4 substeps, solver, bounds.
    P_terminal : array_like, shape (n, n), optional
        Terminal weight ``x_N^T P x_N`` (e.g. the LQR ``P``); zero if omitted.
    w : array_like, shape (nw,) or (N, nw)
        Exogenous parameters (constant or per interval).
        Required when ``F`` has a ``w`` input (no default: a ``ShapeError``
        otherwise); leave it out when it has none.
    raise_on_failure : bool
        If True (default) an unsuccessful solve raises ``NumericalFailure("solver_failed")``;
        if False it is returned with ``success=False``.

    Returns
    -------
    OptimalControlResult
        ``cost`` is ``J*`` = RK4-integrated ``int_0^T x^T Q x + u^T R u dt`` + ``x_N^T P x_N``.
    """
    ocp = MultipleShootingOCP(F=F, Q=Q, R=R, settings=settings, P_terminal=P_terminal)
    return ocp.solve(x0=x0, w=w, raise_on_failure=raise_on_failure)[0]


@dataclass(frozen=True, kw_only=True, eq=False)
class ConvergedCostResult:
    """Outcome of :func:`converged_cost`.

    Attributes
    ----------
    cost : float
        ``J*`` at the longest horizon tried.
    horizons : tuple of float
        Horizons tried [s].
    costs : tuple of float
        ``J*`` for each horizon.
    relative_change : float
        ``|J(T_last) - J(T_prev)| / |J(T_last)|`` of the last doubling.
    converged : bool
        Whether ``relative_change < rel_tol``.
    result : OptimalControlResult
        Solution at the longest horizon.
    """

    cost: float
    horizons: tuple
    costs: tuple
    relative_change: float
    converged: bool
    result: OptimalControlResult


def converged_cost(*, F, x0, Q, R, settings: NMPCSettings, P_terminal=None, w=None,
                   rel_tol: float = 1e-3, max_doublings: int = 6,
                   raise_on_failure: bool = True) -> ConvergedCostResult:
    """Double the horizon (at fixed interval length) until ``J*`` changes by less than ``rel_tol``.

    Parameters
    ----------
    F, x0, Q, R, P_terminal
        As in :func:`solve_open_loop`.
    settings : NMPCSettings
        Settings of the first (shortest) horizon; each doubling doubles ``horizon`` and
        ``intervals`` so the interval length ``h`` stays fixed.
    w : array_like, shape (nw,), optional
        Constant exogenous parameters (a per-interval ``w`` cannot be extended).
    rel_tol : float
        Relative change threshold (default 0.1 %).
    max_doublings : int
        Maximum number of doublings.
    raise_on_failure : bool
        Raise ``NumericalFailure("horizon_not_converged")`` if no doubling meets ``rel_tol``
        (solver failures always raise ``"solver_failed"`` when True); otherwise return with
        ``converged=False``.

    Returns
    -------
    ConvergedCostResult
    """
    check_real(rel_tol, "rel_tol", positive=True)
    max_doublings = check_real(max_doublings, "max_doublings", positive=True, integer=True)
    dyn = check_dynamics(F)
    if dyn.has_w and w is not None:
        w = as_array(w, "w", (dyn.nw,))
    horizons, costs = [], []
    s, res, rel = settings, None, math.inf
    for i in range(max_doublings + 1):
        res = solve_open_loop(F=F, x0=x0, Q=Q, R=R, settings=s, P_terminal=P_terminal, w=w,
                              raise_on_failure=True)
        horizons.append(s.horizon)
        costs.append(res.cost)
        if i > 0:
            rel = abs(costs[-1] - costs[-2]) / max(abs(costs[-1]), 1e-300)
            if rel < rel_tol:
                break
        s = replace(s, horizon=2 * s.horizon, intervals=2 * s.intervals)
    converged = rel < rel_tol
    if not converged and raise_on_failure:
        raise NumericalFailure("horizon_not_converged", f"J* changed by {rel:.3g} (> {rel_tol:g}) at "
                               f"the last doubling; horizons tried {horizons} s, costs {costs}",
                               where="nmpc", state=as_array(x0, "x0", (dyn.nx,)))
    return ConvergedCostResult(cost=costs[-1], horizons=tuple(horizons), costs=tuple(costs),
                               relative_change=rel, converged=converged, result=res)


def example_lq_system(*, lam: float = 1.0):
    """A 4-state linear test system shaped like the paper's error model.

    ``x = (x1, x2)`` with ``x1, x2`` in R^2: ``x1' = -lam x1 + x2``, ``x2' = u`` (u in R^2).

    Parameters
    ----------
    lam : float
        Error-filter gain ``lambda`` [1/s] (> 0).

    Returns
    -------
    F : casadi.Function
        ``(x, u) -> xdot`` with x (4,), u (2,).
    A : numpy.ndarray, shape (4, 4)
    B : numpy.ndarray, shape (4, 2)
    """
    lam = check_real(lam, "lam", positive=True)
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    A = np.block([[-lam * I2, I2], [Z2, Z2]])
    B = np.vstack([Z2, I2])
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    F = dynamics_function(x=x, u=u, xdot=ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u),
                          name="lq_example")
    return F, A, B
