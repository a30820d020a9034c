"""The folder ``wmr codegen`` writes, the pure-C example in it, and the C timing benchmark.

:func:`write_codegen` writes the functions of :mod:`wmr_symbolic.studies.c_export` with
:func:`wmr_symbolic.engines.codegen.generate_c` as **one** C99 file pair ``wmr.c`` / ``wmr.h``
plus the manifest ``wmr.json``, the C API description ``README.md`` and a pure-C closed-loop
example ``example/main.c`` (:func:`example_source`) + ``Makefile``, all or nothing and
byte-identical for the same inputs.  :func:`build_example` and :func:`run_example` compile and
run the example as its Makefile does, and :func:`bench_codegen` times the generated controller
step in C and from Python.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.engines import codegen
from wmr_symbolic.studies.c_export import (
    BASENAME,
    COMMAND,
    N_MONITOR,
    NZ,
    PREFIX,
    SIGNAL_STAGES,
    build_functions,
    codegen_inputs,
    export_loop,
)

__all__ = ["write_codegen", "example_source", "build_example", "run_example", "bench_codegen"]


# ----------------------------------------------------------------------------------------------
# generated text: README and example
# ----------------------------------------------------------------------------------------------

def _c(x: float) -> str:
    r = repr(float(x))
    return r if ("." in r or "e" in r or "inf" in r or "nan" in r) else r + ".0"


def example_source(*, loop, digest: str, command: str = COMMAND) -> str:
    """C99 source of ``example/main.c``: the scenario's straight-line closed loop in pure C.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        Scenario with a ``line`` reference and no disturbance.
    digest : str
        Inputs hash for the header.
    command : str
        Command recorded in the header.

    Returns
    -------
    str
    """
    cfg = loop.config
    if cfg.reference.kind != "line" or cfg.disturbance.active:
        raise WMRInputError(f"config: the C example runs a straight line without disturbance, "
                            f"found reference {cfg.reference.kind!r} and disturbance "
                            f"{'on' if cfg.disturbance.active else 'off'}")
    z0 = loop.z0()
    r = cfg.reference
    z0_text = ",\n    ".join(", ".join(_c(v) for v in z0[i:i + 4]) for i in range(0, NZ, 4))
    return (artifacts.commented_header(command, digest, "c") + f"""\
/* Closed loop of the scenario "{cfg.name}" ({cfg.t_final:g} s at {1 / cfg.dt:g} Hz) in pure C with
   the generated wmr_closed_loop_step; writes the trajectory as CSV (columns t, z) to the file
   given as the first argument, or to stdout.  Build: make (see ../README.md). */
#include <stdio.h>
#include <stdlib.h>
#include "wmr.h"

#define NZ {NZ}
#define N_MONITOR {N_MONITOR}
#define STAGES {SIGNAL_STAGES}
#define STEPS {cfg.steps}L
#define MAX1(n) ((n) > 0 ? (n) : 1)

static const casadi_real DT = {_c(cfg.dt)};
/* straight-line reference: T(t) = START + (SPEED t) DIR */
static const casadi_real START_X = {_c(r.start[0])}, START_Y = {_c(r.start[1])};
static const casadi_real SPEED = {_c(r.speed)};
static const casadi_real DIR_X = {_c(np.cos(r.heading))}, DIR_Y = {_c(np.sin(r.heading))};
/* initial state z = (xp, W, eta, J): pose, wheel speeds, W0, eta0 giving d_hat(0) = d_hat0 */
static const casadi_real Z0[NZ] = {{
    {z0_text}}};

/* ref = (x_T, y_T, dx_T, dy_T, ddx_T, ddy_T) at time t */
static void line_reference(casadi_real t, casadi_real* ref) {{
  ref[0] = START_X + (SPEED * t) * DIR_X;
  ref[1] = START_Y + (SPEED * t) * DIR_Y;
  ref[2] = SPEED * DIR_X;
  ref[3] = SPEED * DIR_Y;
  ref[4] = 0.0;
  ref[5] = 0.0;
}}

static void write_row(FILE* out, casadi_real t, const casadi_real* z) {{
  int i;
  fprintf(out, "%.17g", t);
  for (i = 0; i < NZ; ++i) fprintf(out, ",%.17g", z[i]);
  fputc('\\n', out);
}}

int main(int argc, char** argv) {{
  /* work arrays of the sizes the generated code reports (wmr.h) */
  const casadi_real* arg[MAX1(wmr_closed_loop_step_SZ_ARG)];
  casadi_real* res[MAX1(wmr_closed_loop_step_SZ_RES)];
  casadi_int iw[MAX1(wmr_closed_loop_step_SZ_IW)];
  casadi_real w[MAX1(wmr_closed_loop_step_SZ_W)];
  casadi_real z[NZ], z_next[NZ], monitor[N_MONITOR], ref[6 * STAGES], t, dt_half;
  FILE* out = stdout;
  long k;
  int i, mem;

  if (argc > 2) {{
    fprintf(stderr, "usage: %s [out.csv]\\n", argv[0]);
    return 2;
  }}
  if (argc == 2 && (out = fopen(argv[1], "w")) == NULL) {{
    perror(argv[1]);
    return 1;
  }}
  for (i = 0; i < NZ; ++i) z[i] = Z0[i];
  fprintf(out, "t,x_M,y_M,theta,dphi_R,dphi_L,W_0,W_1,W_2,W_3,W_4,W_5,W_6,W_7,W_8,W_9,"
               "eta_0,eta_1,J\\n");
  wmr_closed_loop_step_incref();
  mem = wmr_closed_loop_step_checkout();
  arg[1] = &t;
  arg[2] = &DT;
  arg[3] = ref;
  arg[4] = NULL; /* slip_rate = 0 */
  arg[5] = NULL; /* slip_acc = 0 */
  arg[6] = NULL; /* tau_d = 0 */
  res[0] = z_next;
  res[1] = monitor;
  dt_half = DT / 2;
  for (k = 0; k < STEPS; ++k) {{
    t = (casadi_real)k * DT;
    write_row(out, t, z);
    line_reference(t, ref);                 /* stage times t, t + dt/2, t + dt */
    line_reference(t + dt_half, ref + 6);
    line_reference(t + DT, ref + 12);
    arg[0] = z;
    if (wmr_closed_loop_step(arg, res, iw, w, mem) != 0) {{
      fprintf(stderr, "wmr_closed_loop_step failed at t = %g\\n", t);
      return 1;
    }}
    for (i = 0; i < NZ; ++i) z[i] = z_next[i];
  }}
  write_row(out, (casadi_real)STEPS * DT, z);
  wmr_closed_loop_step_release(mem);
  wmr_closed_loop_step_decref();
  if (out != stdout && fclose(out) != 0) {{
    perror(argv[1]);
    return 1;
  }}
  return 0;
}}
""")


def _makefile(digest: str, command: str) -> str:
    return (artifacts.commented_header(command, digest, "hash") + """\
# Builds the pure-C closed-loop example: make && ./wmr_example trajectory.csv
CC ?= cc
CFLAGS ?= -std=c99 -pedantic -Wall -Wextra -Werror -O2
LDLIBS = -lm

wmr_example: main.c ../wmr.c ../wmr.h
\t$(CC) $(CFLAGS) -I.. -o $@ main.c ../wmr.c $(LDLIBS)

run: wmr_example
\t./wmr_example trajectory.csv

clean:
\trm -f wmr_example trajectory.csv

.PHONY: run clean
""")


def _sig(entries) -> str:
    def one(e):
        r, c = e["shape"]
        return e["name"] + ("" if (r, c) == (1, 1) else f"[{r}]" if c == 1 else f"[{r}x{c}]")
    return ", ".join(one(e) for e in entries)


def _readme(manifest: dict, cfg, command: str) -> str:
    digest = manifest["inputs_sha256"]
    rows = []
    for name, e in manifest["functions"].items():
        rows.append(f"| `{name}` | `{_sig(e['inputs'])}` | `{_sig(e['outputs'])}` | "
                    f"{e['sz_arg']} | {e['sz_res']} | {e['sz_iw']} | {e['sz_w']} |")
    syms = ", ".join(f"`{s}`" for s in codegen.API_SUFFIXES if s)
    p = ", ".join(f"{k} = {v:g}" for k, v in cfg.params.as_dict().items())
    return artifacts.commented_header(command, digest, "md") + f"""
# Generated C code of the WMR controller

`wmr.c` / `wmr.h` are C99 code generated by CasADi {ca.__version__} from the symbolic model and
the controller of scenario `{cfg.name}` (`wmr_symbolic.studies.c_export`); `wmr.json` is the manifest
(every function with input/output names and shapes, work sizes, the parameters and options used,
and the inputs hash).  Double precision (`casadi_real` = `double`, `casadi_int` =
`long long int`), no dynamic allocation, no global mutable state.  Regenerate with
`{command}` (byte-identical for the same inputs; a test checks that this folder is current).

Baked-in numbers: nominal parameters {p}; controller settings as in `wmr.json` (`parameters`).
The plant function `wmr_plant_rhs` takes the parameter vector `p` (order: m_G, m_w, I_G, I_w,
I_D, a, b, r, lam, L) as its last input.

## Functions

| function | inputs | outputs | SZ_ARG | SZ_RES | SZ_IW | SZ_W |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

* `wmr_controller_step`: the whole controller, `meas = (x_M, y_M, theta, dx_M, dy_M,
  dtheta, dphi_R, dphi_L)` (pose, pose rate, wheel speeds), `ref = (x_T, y_T, dx_T, dy_T,
  ddx_T, ddy_T)`, critic weights `W`, observer state `eta`, time `t`; returns the torque `tau`
  to apply, the rates `W_dot` and `eta_dot` to integrate, and `u_r`, `d_hat`, the error state
  `x = (e_p, de_p + lam e_p)`.
* `wmr_policy` (19), `wmr_critic_value` (V = W' Phi(x)), `wmr_observer` (`d_hat = eta +
  rho(x)` and `eta_dot` of (22)), `wmr_plant_rhs` (`xp = (x_M, y_M, theta, dphi_R, dphi_L)`).
* `wmr_closed_loop_step`: one classical RK4 step of plant + controller for software in the
  loop, `z = (xp[5], W[10], eta[2], J)` with `J` the accumulated cost; `monitor = (tau, u_r,
  x, d_hat, det_kappa, omega)` at the step start.  The signals `ref`, `slip_rate`, `slip_acc`,
  `tau_d` are **matrices with one column per RK4 stage time** `t`, `t + dt/2`, `t + dt`
  (column-major: `ref[6*j + i]` is entry `i` at stage `j`).  This reproduces the Python
  fixed-step simulation (`WMRClosedLoop.simulate`) to rounding for any time-varying signal.
  A `NULL` signal pointer means all zeros.

## Calling convention

Every function has the CasADi signature

```c
int F(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
```

`arg[i]` points to the nonzeros of input `i` (dense, column-major), `res[j]` to a buffer for
output `j`; the call returns 0 on success.  A `NULL` input means all zeros, a `NULL` output is
not computed.  The caller owns all memory:

* `arg`: `F_SZ_ARG` pointers, `res`: `F_SZ_RES` pointers, `iw`: `F_SZ_IW` `casadi_int`,
  `w`: `F_SZ_W` `casadi_real` (macros in `wmr.h`, the table above, and `wmr.json`).  Only the
  first `F_n_in()` / `F_n_out()` entries of `arg` / `res` are set by the caller; the rest is
  scratch space.  A size can be 0: declare at least one element (`x[N > 0 ? N : 1]`) to stay
  within C99.
* The same sizes are returned at run time by `F_work(&sz_arg, &sz_res, &sz_iw, &sz_w)`
  (counts) and `F_work_bytes(...)` (bytes), e.g. to allocate from a pool.
* They are the sizes of the *generated* code; they may be smaller than `Function.sz_w()` of
  the in-memory CasADi function (CasADi's virtual machine keeps one work entry per register).

Further entry points per function: {syms}; per file: `wmr_casadi_version`,
`wmr_casadi_int_size`, `wmr_casadi_real_size`.  No other symbol is exported from a shared
object built with `-fvisibility=hidden -DGCC_HASCLASSVISIBILITY` (internal helpers such as
`wmr_sq` carry the prefix but are hidden).

Calling a controller step (1 kHz loop, one thread):

```c
#include "wmr.h"
#define MAX1(n) ((n) > 0 ? (n) : 1)
const casadi_real* arg[MAX1(wmr_controller_step_SZ_ARG)];
casadi_real* res[MAX1(wmr_controller_step_SZ_RES)];
casadi_int iw[MAX1(wmr_controller_step_SZ_IW)];
casadi_real w[MAX1(wmr_controller_step_SZ_W)];
casadi_real meas[8], ref[6], W[10], eta[2], t;      /* filled by the application */
casadi_real tau[2], W_dot[10], eta_dot[2];
int mem;

wmr_controller_step_incref();                        /* once, at start-up */
mem = wmr_controller_step_checkout();
/* every sample: */
arg[0] = meas; arg[1] = ref; arg[2] = W; arg[3] = eta; arg[4] = &t;
res[0] = tau; res[1] = W_dot; res[2] = eta_dot;
res[3] = 0; res[4] = 0; res[5] = 0;                  /* u_r, d_hat, x not needed */
if (wmr_controller_step(arg, res, iw, w, mem)) {{ /* error */ }}
/* apply tau; integrate W += dt * W_dot, eta += dt * eta_dot (or a better scheme) */
/* at shutdown: */
wmr_controller_step_release(mem);
wmr_controller_step_decref();
```

## Thread safety

The generated functions have no mutable static data: `F_checkout` returns 0,
`F_release`/`F_incref`/`F_decref` do nothing and `mem` is unused.  Concurrent calls from several
threads are safe **as long as each thread has its own `arg`, `res`, `iw`, `w` and output
buffers**.  Keep the pattern above anyway (incref/checkout once per thread at initialisation,
under a lock; release/decref at shutdown): CasADi's checkout/release use unprotected static
counters for functions that do need memory, so the pattern stays correct if such a function is
added later.

## Building

```sh
cc -std=c99 -pedantic -Wall -Wextra -Werror -O2 -c wmr.c            # object file
cc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -DGCC_HASCLASSVISIBILITY \\
   -o libwmr.so wmr.c -lm                                         # shared library
```

The code compiles warning-free with `-std=c99 -pedantic -Wall -Wextra -Werror` (the only
suppressed warning, `-Wunused-parameter` of CasADi's uniform signature, is switched off by a
`#pragma` inside `wmr.c`) and runs clean under `-fsanitize=address,undefined`.  Keep the ISO C
floating-point semantics (no `-ffast-math`, no `-ffp-contract=fast`) to reproduce CasADi's
results to rounding.  `casadi.external("wmr_policy", "libwmr.so")` loads a function back into
CasADi.

## Example: the closed loop in pure C

`example/main.c` runs scenario `{cfg.name}` ({cfg.t_final:g} s at {1 / cfg.dt:g} Hz, straight
line at {cfg.reference.speed:g} m/s, no disturbance) with `wmr_closed_loop_step`, the reference
computed in C at the three stage times of every step, and writes the trajectory (`t`, `z`) as
CSV to the file named on the command line (or to stdout):

```sh
cd example && make && ./wmr_example trajectory.csv
# or, without make:
cc -std=c99 -pedantic -Wall -Wextra -Werror -O2 -I.. -o wmr_example main.c ../wmr.c -lm
```

The result matches `WMRClosedLoop(BUILTIN["{cfg.name}"], jit=False).simulate()` (its `xp`, `W`,
`eta`) to 1e-9 over the whole run (test `tests/test_wmr_codegen.py`).
"""


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------

def write_codegen(*, out_dir="generated", config=None, loop=None, command: str = COMMAND,
                  progress=None) -> dict:
    """Write the generated C code, manifest, README and example into ``out_dir``.

    Files: ``wmr.c``, ``wmr.h``, ``wmr.json``, ``README.md``, ``example/main.c``,
    ``example/Makefile``.  All or nothing (:func:`wmr_symbolic.core.artifacts.staged_output`), and
    byte-identical when regenerated from the same inputs.

    Parameters
    ----------
    out_dir : path-like
        Output folder (default ``generated``).
    config : wmr_symbolic.robot.scenarios.ScenarioConfig, optional
        Scenario (default ``line_nominal``); the example needs a straight line without
        disturbance.  Ignored if ``loop`` is given.
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop, optional
        An existing closed loop built with ``jit=False``.
    command : str
        Command recorded in the headers.
    progress : callable, optional
        ``progress(message)`` for status messages.

    Returns
    -------
    dict
        The manifest (also written as ``wmr.json``), with ``files`` listing every written file
        and ``timing`` removed (times are not written, to stay deterministic).
    """
    artifacts.probe_writable(out_dir)
    say = progress or (lambda msg: None)
    if loop is None:
        say("building the closed loop (model derivation, ~10 s) ...")
        loop = export_loop(config)
    cfg = loop.config
    funcs = build_functions(loop=loop)
    inputs = codegen_inputs(cfg)
    say("generating C code ...")
    with artifacts.staged_output(out_dir) as stage:
        manifest = codegen.generate_c(funcs, out_dir=stage, basename=BASENAME, prefix=PREFIX,
                                      command=command, inputs=inputs)
        manifest["parameters"] = inputs
        manifest["files"].update({"readme": "README.md", "example": "example/main.c",
                                  "makefile": "example/Makefile"})
        manifest["signal_stages"] = inputs["signal_stages"]
        stage.write_text(BASENAME + ".json", artifacts.json_text(manifest))
        digest = manifest["inputs_sha256"]
        stage.write_text("README.md", _readme(manifest, cfg, command))
        stage.write_text("example/main.c", example_source(loop=loop, digest=digest,
                                                          command=command))
        stage.write_text("example/Makefile", _makefile(digest, command))
    return manifest


# ----------------------------------------------------------------------------------------------
# building and running the example
# ----------------------------------------------------------------------------------------------

def build_example(*, generated_dir="generated", out_dir, compiler: str = "cc",
                  flags=codegen.DEFAULT_FLAGS, optimize: str = "-O2",
                  timeout: float = 600.0) -> Path:
    """Compile ``example/main.c`` with ``wmr.c`` into ``<out_dir>/wmr_example``.

    The one-line equivalent of ``make`` in ``generated/example`` (same flags), usable on a copy
    elsewhere (tests build in a temporary folder).

    Returns
    -------
    pathlib.Path
        The executable.

    Raises
    ------
    wmr_symbolic.engines.codegen.CompileError
        The compiler failed (its stderr is in the message).
    """
    gen = Path(generated_dir)
    main_c, wmr_c = gen / "example" / "main.c", gen / (BASENAME + ".c")
    if not main_c.is_file() or not wmr_c.is_file():
        raise WMRInputError(f"generated_dir: expected {BASENAME}.c and example/main.c in "
                            f"{str(gen)!r}, found them missing")
    out = artifacts.check_writable(out_dir)
    exe = out / "wmr_example"
    cmd = [compiler, *flags, optimize, "-I", str(gen), "-o", str(exe), str(main_c), str(wmr_c),
           "-lm"]
    r = codegen.run_tool(cmd, what="compiling the C example", timeout=timeout)
    if r.returncode != 0:
        raise codegen.CompileError(f"compiling example/main.c: expected exit status 0, found "
                                   f"{r.returncode}", command=cmd, returncode=r.returncode,
                                   stderr=r.stderr)
    return exe


def run_example(exe, *, out_csv, timeout: float = 600.0) -> np.ndarray:
    """Run the example executable and read its CSV (rows: samples; columns: t, z).

    Returns
    -------
    numpy.ndarray, shape (K, 1 + NZ)
    """
    r = subprocess.run([str(exe), str(out_csv)], capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise codegen.CompileError(f"running {Path(exe).name}: expected exit status 0, found "
                                   f"{r.returncode}", command=[exe], returncode=r.returncode,
                                   stderr=r.stderr)
    return np.loadtxt(out_csv, delimiter=",", skiprows=1, ndmin=2)


# ----------------------------------------------------------------------------------------------
# benchmark
# ----------------------------------------------------------------------------------------------

_BENCH_C = r"""/* Timing harness of wmr_controller_step (wmr_symbolic.studies.c_folder.bench_codegen). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "wmr.h"
#define MAX1(n) ((n) > 0 ? (n) : 1)

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char** argv) {
  const casadi_real* arg[MAX1(wmr_controller_step_SZ_ARG)];
  casadi_real* res[MAX1(wmr_controller_step_SZ_RES)];
  casadi_int iw[MAX1(wmr_controller_step_SZ_IW)];
  casadi_real w[MAX1(wmr_controller_step_SZ_W)];
  casadi_real meas[8] = {-0.05, 0.03, 0.1, 0.4, 0.02, 0.05, 3.0, 3.2};
  casadi_real ref[6] = {0.0, 0.0, 0.5, 0.0, 0.0, 0.0};
  casadi_real W[10] = {1, 0, 0, 0, 1, 0, 0, 1, 0, 1};
  casadi_real eta[2] = {0.1, -0.1}, t = 0.0;
  casadi_real tau[2], W_dot[10], eta_dot[2], u_r[2], d_hat[2], x[4];
  double t0, t1, acc = 0.0;
  long n = argc > 1 ? atol(argv[1]) : 1000000L, k;
  int mem, rep;
  double best = 1e300;
  arg[0] = meas; arg[1] = ref; arg[2] = W; arg[3] = eta; arg[4] = &t;
  res[0] = tau; res[1] = W_dot; res[2] = eta_dot; res[3] = u_r; res[4] = d_hat; res[5] = x;
  wmr_controller_step_incref();
  mem = wmr_controller_step_checkout();
  for (rep = 0; rep < 3; ++rep) {
    t0 = now();
    for (k = 0; k < n; ++k) {
      t = 1e-3 * (double)k;
      meas[0] = -0.05 + 1e-9 * (double)(k & 1023);
      if (wmr_controller_step(arg, res, iw, w, mem)) return 1;
      acc += tau[0] + W_dot[0] + eta_dot[1];
    }
    t1 = now();
    if (t1 - t0 < best) best = t1 - t0;
  }
  wmr_controller_step_release(mem);
  wmr_controller_step_decref();
  printf("%.6f %ld %.17g\n", 1e9 * best / (double)n, n, acc);
  return 0;
}
"""


def bench_codegen(*, n_calls: int = 1_000_000, n_python_calls: int = 5000, config=None,
                  loop=None, compiler: str = "cc") -> dict:
    """Time the generated controller step in C and the same function called from Python.

    In one run: builds the functions (``jit=False``), generates the C code into a temporary
    folder, compiles it as a shared library (``-O2``, timed) and with a C timing harness
    (``-O2``) that calls ``wmr_controller_step`` ``n_calls`` times (best of 3 repetitions),
    and calls the in-memory CasADi function (virtual machine) and the compiled one
    (``casadi.external``) from Python ``n_python_calls`` times each.

    Parameters
    ----------
    n_calls : int
        Calls in the C timing loop (per repetition).
    n_python_calls : int
        Calls from Python.
    config : wmr_symbolic.robot.scenarios.ScenarioConfig, optional
        Scenario (default ``line_nominal``).
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop, optional
        An existing closed loop with ``jit=False`` (its build time is then not measured).
    compiler : str
        The C compiler.

    Returns
    -------
    dict
        ``c_ns_per_call`` (pure C loop), ``python_ns_per_call`` (in-memory
        ``casadi.Function`` from Python), ``python_external_ns_per_call`` (compiled code via
        ``casadi.external`` from Python), ``build_s`` (closed loop construction, ``None`` if
        ``loop`` was given), ``codegen_s`` (C generation, all files), ``compile_s`` (``wmr.c`` to
        a shared library, ``-O2``), ``n_calls``, ``n_python_calls``, ``c_checksum``,
        ``target_ns`` (150).
    """
    for name, v in (("n_calls", n_calls), ("n_python_calls", n_python_calls)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise WMRInputError(f"{name}: expected an integer >= 1, found {v!r}")
    build_s = None
    if loop is None:
        t0 = time.perf_counter()
        loop = export_loop(config)
        build_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="wmr-bench-codegen-") as tmp:
        gen = Path(tmp, "generated")
        t0 = time.perf_counter()
        write_codegen(out_dir=gen, loop=loop)
        codegen_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        so = codegen.compile_shared(gen / (BASENAME + ".c"), out_dir=Path(tmp, "lib"),
                                    compiler=compiler)
        compile_s = time.perf_counter() - t0
        harness = Path(tmp, "bench.c")
        harness.write_text(_BENCH_C, encoding="utf-8")
        exe = Path(tmp, "bench")
        cmd = [compiler, *codegen.DEFAULT_FLAGS, "-O2", "-I", str(gen), "-o", str(exe),
               str(harness), str(gen / (BASENAME + ".c")), "-lm"]
        r = codegen.run_tool(cmd, what="compiling the timing harness")
        if r.returncode != 0:
            raise codegen.CompileError("compiling the timing harness: expected exit status 0, "
                                       f"found {r.returncode}", command=cmd,
                                       returncode=r.returncode, stderr=r.stderr)
        run = subprocess.run([str(exe), str(n_calls)], capture_output=True, text=True,
                             timeout=600)
        if run.returncode != 0:
            raise codegen.CompileError(f"running the timing harness: expected exit status 0, "
                                       f"found {run.returncode}", command=[exe, n_calls],
                                       returncode=run.returncode, stderr=run.stderr)
        c_ns, _, checksum = run.stdout.split()
        ext = ca.external("wmr_controller_step", str(so))
        py = {}
        args = (np.array([-0.05, 0.03, 0.1, 0.4, 0.02, 0.05, 3.0, 3.2]),
                np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0]), np.array(loop.config.W0),
                np.array([0.1, -0.1]), 0.0)
        for key, f in (("python_ns_per_call", loop.controller),
                       ("python_external_ns_per_call", ext)):
            f(*args)
            t0 = time.perf_counter()
            for _ in range(n_python_calls):
                f(*args)
            py[key] = 1e9 * (time.perf_counter() - t0) / n_python_calls
        del ext
    return {"c_ns_per_call": float(c_ns), **py, "build_s": build_s, "codegen_s": codegen_s,
            "compile_s": compile_s, "n_calls": n_calls, "n_python_calls": n_python_calls,
            "c_checksum": float(checksum), "target_ns": 150.0}
