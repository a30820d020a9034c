"""The folder ``wmr codegen`` writes, the pure-C example in it, and the C timing benchmark.

:func:`write_codegen` writes the functions of :mod:`wmr_symbolic.studies.c_export` with
:func:`wmr_symbolic.engines.codegen.generate_c` as **one** C99 file pair ``wmr.c`` / ``wmr.h``
plus the manifest ``wmr.json``, the guarded entry points ``wmr_guard.c`` / ``wmr_guard.h``
(:func:`guard_source`), the C API description ``README.md`` and a pure-C closed-loop example
``example/main.c`` (:func:`example_source`) + ``Makefile``, all or nothing and byte-identical
for the same inputs.  :func:`build_example` and :func:`run_example` compile and run the example
as its Makefile does, :func:`build_guard_driver` and :func:`run_guard_cases` call the guarded
entry point from C (optionally under the sanitizers), :func:`bench_codegen` times the generated
controller step in C and from Python, and :func:`bench_codegen_options` compares code-generation
and compiler options in one run.

The guarded entry point
-----------------------
``wmr_guard.c`` is C written by this module (not by CasADi): for each controller configuration
``<prefix>`` (``wmr_``, and ``wmr_learned_`` with a ``learned`` variant) a function
``int <prefix>controller_guarded(const casadi_real* meas, const casadi_real* ref,
casadi_real* W, casadi_real* eta, casadi_real t, casadi_real dt, casadi_real* tau)`` that checks
its inputs, calls the generated ``<prefix>controller_update`` with stack work arrays, checks
det κ and the results, and only then writes the torque and the next state.  Its constants (the
torque bound and the κ margins of the configuration,
:func:`~wmr_symbolic.studies.c_export.guard_settings`) are macros in ``wmr_guard.h``; the status
codes are
:data:`~wmr_symbolic.studies.c_export.GUARD_STATUS`.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError, WMRTypeError
from wmr_symbolic.engines import codegen, cverify
from wmr_symbolic.studies.c_export import (
    BASENAME,
    COMMAND,
    GUARD_STATUS,
    N_MONITOR,
    NZ,
    PREFIX,
    SIGNAL_STAGES,
    VARIANT_PREFIXES,
    GuardSettings,
    build_functions,
    codegen_inputs,
    default_variants,
    export_loop,
    guard_settings,
    variant_loops,
)

__all__ = ["write_codegen", "example_source", "guard_source", "build_example", "run_example",
           "build_guard_driver", "run_guard_cases", "bench_codegen", "bench_codegen_options",
           "GUARD_BASENAME"]

#: Base name of the guarded entry points (``wmr_guard.c``, ``wmr_guard.h``).
GUARD_BASENAME = "wmr_guard"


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


def _guard_signature(update, prefix: str) -> tuple:
    """C parameter list of ``<prefix>controller_guarded`` and the roles of its arguments.

    Returns ``(params, inputs, states)``: ``params`` the C parameter text, ``inputs`` the
    controller inputs ``(name, nnz, kind)`` with kind ``"state"`` (in/out pointer), ``"scalar"``
    (by value) or ``"vector"`` (const pointer), ``states`` the state names.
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


def _macro(prefix: str, what: str) -> str:
    return prefix.upper() + what


def guard_source(updates, *, settings, labels, digest: str, command: str = COMMAND) -> tuple:
    """C99 text of ``wmr_guard.c`` and ``wmr_guard.h``: one guarded entry point per prefix.

    Parameters
    ----------
    updates : dict of str to casadi.Function
        ``{prefix: <prefix>controller_update}``
        (:func:`~wmr_symbolic.studies.c_export.build_functions`).
    settings : dict of str to GuardSettings
        ``{prefix: settings}``, generated as the macros ``<PREFIX>TORQUE_BOUND``,
        ``<PREFIX>KAPPA_MARGIN`` and ``<PREFIX>DET_KAPPA_MARGIN``.
    labels : dict of str to str
        ``{prefix: text}`` naming the configuration in the comments.
    digest : str
        Inputs hash for the headers.
    command : str
        Command recorded in the headers.

    Returns
    -------
    (str, str)
        The ``.c`` and the ``.h`` text.
    """
    if set(updates) != set(settings) or set(updates) != set(labels):
        raise WMRInputError(f"settings, labels: expected the prefixes {sorted(updates)}, found "
                            f"{sorted(settings)} and {sorted(labels)}")
    width = max(len(c[0]) for c in GUARD_STATUS)
    status = "\n".join(f"#define {c[0]:<{width}} {c[1]}  /* {c[2]} */" for c in GUARD_STATUS)
    h = [artifacts.commented_header(command, digest, "c"),
         f"/* Guarded controller entry points (wmr_symbolic.studies.c_folder.guard_source); see\n"
         f"   README.md, section \"Guarded entry point\".  Link with {BASENAME}.c. */\n"
         f"#ifndef WMR_GUARD_H\n#define WMR_GUARD_H\n\n#include \"{BASENAME}.h\"\n\n"
         "#ifdef __cplusplus\nextern \"C\" {\n#endif\n\n"
         "#ifndef WMR_GUARD_EXPORT\n"
         "  #if defined(_WIN32) || defined(__WIN32__) || defined(__CYGWIN__)\n"
         "    #define WMR_GUARD_EXPORT\n"
         "  #elif defined(__GNUC__) && defined(GCC_HASCLASSVISIBILITY)\n"
         "    #define WMR_GUARD_EXPORT __attribute__ ((visibility (\"default\")))\n"
         "  #else\n    #define WMR_GUARD_EXPORT\n  #endif\n#endif\n\n"
         "/* status codes; >= WMR_GUARD_NONFINITE_INPUT rejects the sample (tau = 0, state "
         "unchanged) */\n" + status + "\n"
         "#define WMR_GUARD_REJECTED(status) ((status) >= WMR_GUARD_NONFINITE_INPUT)\n"]
    c = [artifacts.commented_header(command, digest, "c"),
         f"/* Guarded controller entry points, see {GUARD_BASENAME}.h and README.md. */\n"
         f"#include <math.h>\n\n#include \"{GUARD_BASENAME}.h\"\n\n"
         "#define WMR_GUARD_MAX1(n) ((n) > 0 ? (n) : 1)\n\n"
         "static int wmr_guard_all_finite(const casadi_real* v, int n) {\n"
         "  int i;\n  for (i = 0; i < n; ++i) {\n    if (!isfinite(v[i])) return 0;\n  }\n"
         "  return 1;\n}\n"]
    for prefix, update in updates.items():
        st = settings[prefix]
        if not isinstance(st, GuardSettings):
            raise WMRTypeError(f"settings[{prefix!r}]: expected GuardSettings, found "
                               f"{type(st).__name__}")
        params, inputs, states = _guard_signature(update, prefix)
        fn, up = prefix + "controller_guarded", prefix + "controller_update"
        bound, kmar, dmar = (_macro(prefix, k) for k in
                             ("TORQUE_BOUND", "KAPPA_MARGIN", "DET_KAPPA_MARGIN"))
        nnz_out = {update.name_out(j): int(update.nnz_out(j)) for j in range(update.n_out())}
        h.append(f"\n/* {labels[prefix]} */\n"
                 f"#define {bound} {_c(st.tau_bound)}  /* [N m] controller.torque_bound: "
                 f"|tau_i| <= bound */\n"
                 f"#define {kmar} {_c(st.kappa_margin)}  /* [m] controller.kappa_margin on "
                 f"|e_p1 + L| */\n"
                 f"#define {dmar} {_c(st.det_kappa_margin)}  /* = r^2 {kmar} / (2 b): "
                 f"margin on |det kappa| */\n"
                 f"WMR_GUARD_EXPORT int {fn}({params});\n")
        ptrs = [n for n, _, k in inputs if k != "scalar"] + ["tau"]
        finite = [f"!wmr_guard_all_finite({n}, {k})" if kind != "scalar" else f"!isfinite({n})"
                  for n, k, kind in inputs] + ["!isfinite(dt)"]
        body = [f"\n/* {labels[prefix]}: see {GUARD_BASENAME}.h */",
                f"WMR_GUARD_EXPORT int {fn}({params}) {{",
                f"  const casadi_real* arg[WMR_GUARD_MAX1({up}_SZ_ARG)];",
                f"  casadi_real* res[WMR_GUARD_MAX1({up}_SZ_RES)];",
                f"  casadi_int iw[WMR_GUARD_MAX1({up}_SZ_IW)];",
                f"  casadi_real w[WMR_GUARD_MAX1({up}_SZ_W)];",
                f"  const casadi_real bound = {bound};",
                f"  casadi_real tau_new[{nnz_out['tau']}], tau_raw[{nnz_out['tau_raw']}], "
                f"det_kappa;"]
        body += [f"  casadi_real {n}_next[{nnz_out[n + '_next']}];" for n in states]
        body += ["  int i, mem, flag;",
                 "  if (tau == 0) return WMR_GUARD_BAD_ARGUMENT;",
                 f"  for (i = 0; i < {nnz_out['tau']}; ++i) tau[i] = 0.0;  /* the safe torque "
                 f"until the sample is accepted */",
                 "  if (" + " || ".join(f"{n} == 0" for n in ptrs[:-1]) + ") return "
                 "WMR_GUARD_BAD_ARGUMENT;",
                 "  if (" + "\n      || ".join(finite) + ") return WMR_GUARD_NONFINITE_INPUT;",
                 "  if (dt < 0) return WMR_GUARD_BAD_ARGUMENT;"]
        for i, (n, _, kind) in enumerate(inputs):
            body.append(f"  arg[{i}] = {'&' if kind == 'scalar' else ''}{n};")
        body += [f"  arg[{len(inputs)}] = &dt;", f"  arg[{len(inputs) + 1}] = &bound;"]
        for j in range(update.n_out()):
            o = update.name_out(j)
            target = {"tau": "tau_new", "tau_raw": "tau_raw", "det_kappa": "&det_kappa"}.get(o, o)
            body.append(f"  res[{j}] = {target};")
        body += [f"  mem = {up}_checkout();",
                 f"  flag = {up}(arg, res, iw, w, mem);",
                 f"  {up}_release(mem);",
                 "  if (flag != 0) return WMR_GUARD_EVAL_FAILED;",
                 "  if (!isfinite(det_kappa)) return WMR_GUARD_NONFINITE_OUTPUT;",
                 f"  if (fabs(det_kappa) < {dmar}) return WMR_GUARD_SINGULAR_KAPPA;",
                 "  if (" + "\n      || ".join(
                     [f"!wmr_guard_all_finite(tau_new, {nnz_out['tau']})",
                      f"!wmr_guard_all_finite(tau_raw, {nnz_out['tau_raw']})"]
                     + [f"!wmr_guard_all_finite({n}_next, {nnz_out[n + '_next']})"
                        for n in states]) + ") return WMR_GUARD_NONFINITE_OUTPUT;"]
        for n in states:
            body.append(f"  for (i = 0; i < {nnz_out[n + '_next']}; ++i) {n}[i] = {n}_next[i];")
        body += ["  flag = WMR_GUARD_OK;",
                 f"  for (i = 0; i < {nnz_out['tau']}; ++i) {{",
                 "    tau[i] = tau_new[i];",
                 "    if (fabs(tau_raw[i]) > bound) flag = WMR_GUARD_SATURATED;",
                 "  }",
                 "  return flag;",
                 "}"]
        c.append("\n".join(body) + "\n")
    h.append("\n#ifdef __cplusplus\n} /* extern \"C\" */\n#endif\n\n#endif /* WMR_GUARD_H */\n")
    return "".join(c), "".join(h)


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


def _guard_readme(manifest: dict) -> str:
    guard = manifest["guard"]
    first = next(iter(guard.values()))
    status = "\n".join(f"| `{c[0]}` | {c[1]} | {c[2]} |" for c in GUARD_STATUS)
    consts = []
    for prefix, g in guard.items():
        st = g["settings"]
        consts += [f"| `{g['macros']['torque_bound']}` | {_c(st['tau_bound'])} N m | "
                   f"`controller.torque_bound` of {g['label']} |",
                   f"| `{g['macros']['kappa_margin']}` | {_c(st['kappa_margin'])} m | "
                   f"`controller.kappa_margin`: margin on abs(e_p1 + L) |",
                   f"| `{g['macros']['det_kappa_margin']}` | {_c(st['det_kappa_margin'])} | "
                   f"r^2 `kappa_margin` / (2 b), nominal r, b: margin on abs(det kappa) |"]
    fns = "\n".join(f"int {g['function']}({g['parameters']});" for g in guard.values())
    return f"""
## Guarded entry point (for an embedded controller)

`{GUARD_BASENAME}.c` / `{GUARD_BASENAME}.h` (C written by `wmr_symbolic.studies.c_folder`, not
by CasADi) add one function per controller configuration that a control loop can call as it is:

```c
#include "{GUARD_BASENAME}.h"
{fns}
```

One call is one controller sample.  In this order it

1. returns `WMR_GUARD_BAD_ARGUMENT` for a null pointer (after setting `tau` to zero, if `tau`
   itself is not null);
2. returns `WMR_GUARD_NONFINITE_INPUT` if any entry of `meas`, `ref`, `W`, `eta`, `t` or `dt`
   is NaN or +-Inf, and `WMR_GUARD_BAD_ARGUMENT` if `dt < 0`;
3. evaluates `{first['update']}` (work arrays on the stack: no allocation, no global state,
   re-entrant): the torque `tau_raw` of `wmr_controller_step`, the torque saturated to
   `tau_i = min(max(tau_raw_i, -B), B)` with `B` the configuration's `TORQUE_BOUND`, the next
   state `W + dt W_dot`, `eta + dt eta_dot` (one explicit Euler step; the observer is fed the
   *applied*, saturated torque, so that d_hat does not take up the clipped part), and det kappa;
4. returns `WMR_GUARD_NONFINITE_OUTPUT` if det kappa is not finite, `WMR_GUARD_SINGULAR_KAPPA`
   if `|det kappa| < DET_KAPPA_MARGIN` (det kappa = -r^2 (e_p1 + L) / (2 b): the tracked point
   is within `KAPPA_MARGIN` of the singular set e_p1 + L = 0, where kappa^-1 and the torque do
   not exist), and `WMR_GUARD_NONFINITE_OUTPUT` if the torque or the next state is not finite;
5. writes `tau` and the next `W`, `eta` and returns `WMR_GUARD_SATURATED` if some
   `|tau_raw_i| > B`, else `WMR_GUARD_OK`.

A rejected sample (status >= 2, `WMR_GUARD_REJECTED(status)`) leaves `W` and `eta` unchanged
and sets `tau` to the safe torque **0** (both wheels unpowered; the robot coasts), and the
application decides what to do next (stop, retry with the next measurement).  Saturation is
not a rejection.

| status | value | meaning |
|---|---|---|
{status}

Constants (macros in `{GUARD_BASENAME}.h`, generated from the configuration; the guard has no
other physical numbers):

| macro | value | from |
|---|---|---|
{chr(10).join(consts)}

```c
casadi_real meas[8], ref[6], t, tau[2];              /* filled by the application */
casadi_real W[10] = {{1, 0, 0, 0, 1, 0, 0, 1, 0, 1}}, eta[2] = {{0, 0}};  /* W0, eta0 */
int status = {first['function']}(meas, ref, W, eta, t, 0.001, tau);
if (WMR_GUARD_REJECTED(status)) {{ /* tau = 0, W and eta unchanged: react */ }}
/* apply tau (clipped if status == WMR_GUARD_SATURATED) */
```

Build it together with `{BASENAME}.c` (section "Building"; `WMR_GUARD_EXPORT` exports the
entry points from a shared library built with `-fvisibility=hidden`).  Keep the ISO C
floating-point semantics: `-ffast-math` lets the compiler assume that no NaN or Inf exists and
remove the checks.  The guard evaluates first and checks afterwards, so at the singular set the
arithmetic divides by zero and produces +-Inf or NaN before the sample is rejected: this needs
IEEE 754 arithmetic without traps (C99 Annex F, the default of GCC and Clang on every target with
a floating-point unit); do not enable floating-point exception traps (`feenableexcept`) around
the call.
"""


def _variants_readme(manifest: dict) -> str:
    variants = manifest["parameters"].get("variants", {})
    known = ", ".join(f"`{n}`: `{p}`" for n, p in VARIANT_PREFIXES.items())
    if not variants:
        return (f"\n## Controller variants\n\nThis folder holds one controller configuration "
                f"(`paper`, prefix `{PREFIX}`).\n`write_codegen(variants={{\"learned\": cfg}})` "
                f"(`wmr_symbolic.studies.c_folder`) adds a second\none with its own fixed "
                f"prefix (prefixes: {known}).\n")
    rows = "\n".join(
        f"| `{name}` | `{v['prefix']}` | `{v['scenario']}` | "
        + ", ".join(f"`{v['prefix']}{f}`" for f in ("controller_step", "controller_update",
                                                     "controller_guarded")) + " |"
        for name, v in variants.items())
    return f"""
## Controller variants

Besides the primary configuration (`paper`, prefix `{PREFIX}`), this folder exports the
controller of the configurations below, each with its own fixed symbol prefix (prefixes:
{known}), its own nominal parameters and controller settings baked in (`{BASENAME}.json`,
`parameters.variants`), and the same signatures as the `{PREFIX}` functions.

| variant | prefix | scenario | functions |
|---|---|---|---|
{rows}
"""


def _readme(manifest: dict, cfg, command: str) -> str:
    digest = manifest["inputs_sha256"]
    rows = []
    ops = manifest["operations"]
    for name, e in manifest["functions"].items():
        rows.append(f"| `{name}` | `{_sig(e['inputs'])}` | `{_sig(e['outputs'])}` | "
                    f"{e['sz_arg']} | {e['sz_res']} | {e['sz_iw']} | {e['sz_w']} | "
                    f"{ops[name]['c_statements']} |")
    rewritten = manifest["parameters"]["rewritten"]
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

| function | inputs | outputs | SZ_ARG | SZ_RES | SZ_IW | SZ_W | statements |
|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

`statements`: assignments in the generated C body (constants, input reads, operations).  The
controller functions {", ".join(f"`{n}`" for n in rewritten) or "(none)"} are generated
from a rewritten expression graph (`wmr_symbolic.engines.codegen.fewer_operations`: linear
combinations of the numeric parameters collected, common denominators, shared reciprocals,
sub-products and sub-sums) that equals the simulator's controller to rounding, not bitwise; the
other functions are the simulator's graphs as they are (CasADi `cse` on).

* `wmr_controller_step`: the whole controller, `meas = (x_M, y_M, theta, dx_M, dy_M,
  dtheta, dphi_R, dphi_L)` (pose, pose rate, wheel speeds), `ref = (x_T, y_T, dx_T, dy_T,
  ddx_T, ddy_T)`, critic weights `W`, observer state `eta`, time `t`; returns the torque `tau`
  to apply, the rates `W_dot` and `eta_dot` to integrate, and `u_r`, `d_hat`, the error state
  `x = (e_p, de_p + lam e_p)`.
* `wmr_policy` (19), `wmr_critic_value` (V = W' Phi(x)), `wmr_observer` (`d_hat = eta +
  rho(x)` and `eta_dot` of (22)), `wmr_plant_rhs` (`xp = (x_M, y_M, theta, dphi_R, dphi_L)`).
* `wmr_controller_update`: one controller sample without checks (what the guarded entry
  point below calls): `tau` saturated to `+-tau_bound`, `W_next = W + dt W_dot`, `eta_next =
  eta + dt eta_dot` with the observer fed the saturated torque, the unsaturated `tau_raw` and
  `det_kappa`.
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

The guarded entry points below keep their work arrays on the stack and are re-entrant in the
same sense.
{_guard_readme(manifest)}{_variants_readme(manifest)}
## Building

```sh
cc -std=c99 -pedantic -Wall -Wextra -Werror -O2 -c wmr.c wmr_guard.c   # object files
cc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -DGCC_HASCLASSVISIBILITY \\
   -o libwmr.so wmr.c wmr_guard.c -lm                                # shared library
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

def write_codegen(*, out_dir="generated", config=None, loop=None, variants=None,
                  rewrite: bool = True, command: str = COMMAND, progress=None,
                  cache=None) -> dict:
    """Write the generated C code, manifest, README and example into ``out_dir``.

    Files: ``wmr.c``, ``wmr.h``, ``wmr.json``, ``wmr_guard.c``, ``wmr_guard.h``, ``README.md``,
    ``example/main.c``, ``example/Makefile``.  All or nothing
    (:func:`wmr_symbolic.core.artifacts.staged_output`), and byte-identical when regenerated
    from the same inputs.

    Parameters
    ----------
    out_dir : path-like
        Output folder (default ``generated``).
    config : wmr_symbolic.robot.scenarios.ScenarioConfig, optional
        Scenario of the primary (``paper``, prefix ``wmr_``) controller, the plant and the
        example (default ``line_nominal``); the example needs a straight line without
        disturbance.  Ignored if ``loop`` is given.
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop, optional
        An existing closed loop built with ``jit=False``.
    variants : dict of str to ScenarioConfig or WMRClosedLoop, optional
        Further controller configurations with fixed prefixes
        (:data:`~wmr_symbolic.studies.c_export.VARIANT_PREFIXES`), e.g. ``{"learned": cfg}``
        for ``wmr_learned_controller_step`` / ``_update`` / ``_guarded``.  Default
        (None): :func:`~wmr_symbolic.studies.c_export.default_variants` of the primary
        scenario, i.e. its ``learned`` preset; ``{}`` exports the ``paper`` controller only.
    rewrite : bool
        Generate the controller functions from the rewritten graph
        (:func:`wmr_symbolic.engines.codegen.fewer_operations`, default).
    command : str
        Command recorded in the headers.
    progress : callable, optional
        ``progress(message)`` for status messages.
    cache : wmr_symbolic.core.cache.ResultCache, optional
        Keep and reuse the rewritten controller graphs there
        (:func:`~wmr_symbolic.studies.c_export.rewritten`); the files do not depend on it.

    Returns
    -------
    dict
        The manifest (also written as ``wmr.json``), with ``files`` listing every written
        file, ``guard`` (per prefix: entry point, parameters, settings, macros),
        ``status_codes`` and ``operations`` (per function: ``instructions`` of the CasADi
        function and ``c_statements`` of its generated body).
    """
    artifacts.probe_writable(out_dir)
    say = progress or (lambda msg: None)
    if loop is None:
        say("building the closed loop (model derivation, ~10 s) ...")
        loop = export_loop(config)
    cfg = loop.config
    if variants is None:
        variants = default_variants(cfg)
    loops = variant_loops(variants)
    funcs = build_functions(loop=loop, variants=loops, rewrite=rewrite, cache=cache)
    inputs = codegen_inputs(cfg, variants=loops, rewrite=rewrite)
    configs = {PREFIX: ("paper", cfg)}
    configs.update({VARIANT_PREFIXES[n]: (n, vl.config) for n, vl in loops.items()})
    say("generating C code ...")
    with artifacts.staged_output(out_dir) as stage:
        manifest = codegen.generate_c(funcs, out_dir=stage, basename=BASENAME, prefix=PREFIX,
                                      command=command, inputs=inputs)
        digest = manifest["inputs_sha256"]
        c_text = (stage.root / (BASENAME + ".c")).read_text(encoding="utf-8")
        manifest["parameters"] = inputs
        manifest["operations"] = {
            name: {"instructions": int(f.n_instructions()),
                   "c_statements": codegen.count_c_statements(c_text, name)}
            for name, f in funcs.items()}
        updates = {p: funcs[p + "controller_update"] for p in configs}
        settings = {p: guard_settings(c) for p, (_, c) in configs.items()}
        labels = {p: f"configuration \"{n}\" (scenario {c.name}, prefix {p})"
                  for p, (n, c) in configs.items()}
        guard_c, guard_h = guard_source(updates, settings=settings, labels=labels,
                                        digest=digest, command=command)
        manifest["guard"] = {}
        for p, update in updates.items():
            params, _, _ = _guard_signature(update, p)
            manifest["guard"][p] = {
                "function": p + "controller_guarded", "update": p + "controller_update",
                "parameters": params, "label": labels[p], "settings": vars(settings[p]).copy(),
                "macros": {k: _macro(p, k.upper()) for k in
                           ("torque_bound", "kappa_margin", "det_kappa_margin")}}
        manifest["status_codes"] = {c[0]: {"value": c[1], "meaning": c[2]} for c in GUARD_STATUS}
        manifest["files"].update({"readme": "README.md", "example": "example/main.c",
                                  "makefile": "example/Makefile",
                                  "guard_c": GUARD_BASENAME + ".c",
                                  "guard_h": GUARD_BASENAME + ".h"})
        manifest["signal_stages"] = inputs["signal_stages"]
        stage.write_text(BASENAME + ".json", artifacts.json_text(manifest))
        stage.write_text(GUARD_BASENAME + ".c", guard_c)
        stage.write_text(GUARD_BASENAME + ".h", guard_h)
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
    return cverify.build_program([main_c, wmr_c], out_dir=out_dir, name="wmr_example",
                                 include_dirs=[gen], flags=flags, optimize=optimize,
                                 compiler=compiler, timeout=timeout)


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
# the guarded entry point from C
# ----------------------------------------------------------------------------------------------

def _guard_driver_source(update, prefix: str) -> str:
    """A C99 program: cases on stdin (inputs, then dt, per line), status/tau/states on stdout."""
    _, inputs, states = _guard_signature(update, prefix)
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
        f"/* Driver of {fn} (wmr_symbolic.studies.c_folder.build_guard_driver): one case per",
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
        Folder written by :func:`write_codegen`.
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
        :func:`~wmr_symbolic.studies.c_export.guarded_reference`); NaN and Inf allowed.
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
    _, inputs, states = _guard_signature(update, PREFIX)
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


# ----------------------------------------------------------------------------------------------
# benchmark
# ----------------------------------------------------------------------------------------------

def _bench_source(*, function: str, monitor: bool = True, repeats: int = 5) -> str:
    """C harness: ``repeats`` timed loops of ``function`` (a controller step), ns per call each."""
    mon = ("res[3] = u_r; res[4] = d_hat; res[5] = x;" if monitor else
           "res[3] = 0; res[4] = 0; res[5] = 0; /* monitor outputs not computed */")
    return f"""/* Timing harness of {function} (wmr_symbolic.studies.c_folder.bench_codegen). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{BASENAME}.h"
#define MAX1(n) ((n) > 0 ? (n) : 1)

static double now(void) {{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}}

int main(int argc, char** argv) {{
  const casadi_real* arg[MAX1({function}_SZ_ARG)];
  casadi_real* res[MAX1({function}_SZ_RES)];
  casadi_int iw[MAX1({function}_SZ_IW)];
  casadi_real w[MAX1({function}_SZ_W)];
  casadi_real meas[8] = {{-0.05, 0.03, 0.1, 0.4, 0.02, 0.05, 3.0, 3.2}};
  casadi_real ref[6] = {{0.0, 0.0, 0.5, 0.0, 0.0, 0.0}};
  casadi_real W[10] = {{1, 0, 0, 0, 1, 0, 0, 1, 0, 1}};
  casadi_real eta[2] = {{0.1, -0.1}}, t = 0.0;
  casadi_real tau[2], W_dot[10], eta_dot[2], u_r[2], d_hat[2], x[4];
  double t0, t1, acc = 0.0;
  long n = argc > 1 ? atol(argv[1]) : 1000000L, k;
  int mem, rep;
  arg[0] = meas; arg[1] = ref; arg[2] = W; arg[3] = eta; arg[4] = &t;
  res[0] = tau; res[1] = W_dot; res[2] = eta_dot; {mon}
  (void)u_r; (void)d_hat; (void)x;
  {function}_incref();
  mem = {function}_checkout();
  for (rep = 0; rep < {repeats}; ++rep) {{
    t0 = now();
    for (k = 0; k < n; ++k) {{
      t = 1e-3 * (double)k;
      meas[0] = -0.05 + 1e-9 * (double)(k & 1023);
      if ({function}(arg, res, iw, w, mem)) return 1;
      acc += tau[0] + W_dot[0] + eta_dot[1];
    }}
    t1 = now();
    printf("%.6f ", 1e9 * (t1 - t0) / (double)n);
  }}
  {function}_release(mem);
  {function}_decref();
  printf("%ld %.17g\\n", n, acc);
  return 0;
}}
"""


def _bench_guard_source(*, repeats: int = 5) -> str:
    """C harness of ``wmr_controller_guarded`` (``dt = 0``: the state stays put)."""
    return f"""/* Timing harness of wmr_controller_guarded (wmr_symbolic.studies.c_folder). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{GUARD_BASENAME}.h"

static double now(void) {{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}}

int main(int argc, char** argv) {{
  casadi_real meas[8] = {{-0.05, 0.03, 0.1, 0.4, 0.02, 0.05, 3.0, 3.2}};
  casadi_real ref[6] = {{0.0, 0.0, 0.5, 0.0, 0.0, 0.0}};
  casadi_real W[10] = {{1, 0, 0, 0, 1, 0, 0, 1, 0, 1}};
  casadi_real eta[2] = {{0.1, -0.1}}, tau[2];
  double t0, t1, acc = 0.0;
  long n = argc > 1 ? atol(argv[1]) : 1000000L, k;
  int rep, status;
  for (rep = 0; rep < {repeats}; ++rep) {{
    t0 = now();
    for (k = 0; k < n; ++k) {{
      meas[0] = -0.05 + 1e-9 * (double)(k & 1023);
      status = wmr_controller_guarded(meas, ref, W, eta, 1e-3 * (double)k, 0.0, tau);
      if (WMR_GUARD_REJECTED(status)) return 1;
      acc += tau[0] + (double)status;
    }}
    t1 = now();
    printf("%.6f ", 1e9 * (t1 - t0) / (double)n);
  }}
  printf("%ld %.17g\\n", n, acc);
  return 0;
}}
"""


def _compile(sources, *, out_dir, name, include, optimize, extra=(), compiler="cc") -> Path:
    exe = Path(out_dir) / name
    cmd = [compiler, *codegen.DEFAULT_FLAGS, optimize, *extra, "-I", str(include), "-o",
           str(exe), *(str(x) for x in sources), "-lm"]
    r = codegen.run_tool(cmd, what=f"compiling the timing harness {name}")
    if r.returncode != 0:
        raise codegen.CompileError(f"compiling the timing harness {name}: expected exit status "
                                   f"0, found {r.returncode}", command=cmd,
                                   returncode=r.returncode, stderr=r.stderr)
    return exe


def _time(exe, n_calls: int) -> tuple:
    run = subprocess.run([str(exe), str(n_calls)], capture_output=True, text=True, timeout=600)
    if run.returncode != 0:
        raise codegen.CompileError(f"running the timing harness {Path(exe).name}: expected exit "
                                   f"status 0, found {run.returncode}", command=[exe, n_calls],
                                   returncode=run.returncode, stderr=run.stderr)
    v = run.stdout.split()
    return [float(x) for x in v[:-2]], float(v[-1])


def _check_count(name, v):
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise WMRInputError(f"{name}: expected an integer >= 1, found {v!r}")


def bench_codegen(*, n_calls: int = 1_000_000, n_python_calls: int = 5000, repeats: int = 5,
                  config=None, loop=None, compiler: str = "cc") -> dict:
    """Time the generated controller step in C and the same function called from Python.

    In one run: builds the functions (``jit=False``), generates the C code into a temporary
    folder (:func:`write_codegen`, the default options), compiles it as a shared library
    (``-O2``, timed) and with C timing harnesses (``-O2``) that call ``wmr_controller_step``
    and ``wmr_controller_guarded`` ``n_calls`` times per repetition, and calls the in-memory
    CasADi function (virtual machine) and the compiled one (``casadi.external``) from Python
    ``n_python_calls`` times each.  :func:`bench_codegen_options` compares options.

    Parameters
    ----------
    n_calls : int
        Calls in the C timing loop (per repetition).
    n_python_calls : int
        Calls from Python.
    repeats : int
        Repetitions of the C timing loop (in the same process).
    config : wmr_symbolic.robot.scenarios.ScenarioConfig, optional
        Scenario (default ``line_nominal``).
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop, optional
        An existing closed loop with ``jit=False`` (its build time is then not measured).
    compiler : str
        The C compiler.

    Returns
    -------
    dict
        ``c_ns_per_call`` (pure C loop, median of the repetitions), ``c_ns_min``,
        ``c_ns_repeats`` (all), ``c_guarded_ns_per_call`` (``wmr_controller_guarded``, median),
        ``c_instructions`` (operations of ``wmr_controller_step``: CasADi instructions),
        ``c_statements`` (statements of its generated C body), ``python_ns_per_call``
        (in-memory ``casadi.Function`` from Python), ``python_external_ns_per_call`` (compiled
        code via ``casadi.external`` from Python), ``build_s`` (closed loop construction,
        ``None`` if ``loop`` was given), ``codegen_s`` (C generation, all files),
        ``compile_s`` (``wmr.c`` to a shared library, ``-O2``), ``n_calls``,
        ``n_python_calls``, ``repeats``, ``c_checksum``, ``target_ns`` (60, issue 10).
    """
    for name, v in (("n_calls", n_calls), ("n_python_calls", n_python_calls),
                    ("repeats", repeats)):
        _check_count(name, v)
    build_s = None
    if loop is None:
        t0 = time.perf_counter()
        loop = export_loop(config)
        build_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="wmr-bench-codegen-") as tmp:
        gen = Path(tmp, "generated")
        t0 = time.perf_counter()
        manifest = write_codegen(out_dir=gen, loop=loop, variants={})  # the paper step only
        codegen_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        so = codegen.compile_shared(gen / (BASENAME + ".c"), out_dir=Path(tmp, "lib"),
                                    compiler=compiler)
        compile_s = time.perf_counter() - t0
        Path(tmp, "bench.c").write_text(
            _bench_source(function="wmr_controller_step", repeats=repeats), encoding="utf-8")
        Path(tmp, "bench_guard.c").write_text(_bench_guard_source(repeats=repeats),
                                              encoding="utf-8")
        exe = _compile([Path(tmp, "bench.c"), gen / (BASENAME + ".c")], out_dir=tmp,
                       name="bench", include=gen, optimize="-O2", compiler=compiler)
        exe_g = _compile([Path(tmp, "bench_guard.c"), gen / (BASENAME + ".c"),
                          gen / (GUARD_BASENAME + ".c")], out_dir=tmp, name="bench_guard",
                         include=gen, optimize="-O2", compiler=compiler)
        times, checksum = _time(exe, n_calls)
        times_g, _ = _time(exe_g, n_calls)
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
    ops = manifest["operations"]["wmr_controller_step"]
    return {"c_ns_per_call": float(np.median(times)), "c_ns_min": float(min(times)),
            "c_ns_repeats": times, "c_guarded_ns_per_call": float(np.median(times_g)),
            "c_instructions": ops["instructions"], "c_statements": ops["c_statements"],
            **py, "build_s": build_s, "codegen_s": codegen_s, "compile_s": compile_s,
            "n_calls": n_calls, "n_python_calls": n_python_calls, "repeats": repeats,
            "c_checksum": checksum, "target_ns": 60.0}


#: The variants of :func:`bench_codegen_options`: label -> (graph, CasADi options, compiler
#: flags, monitor outputs computed, harness).  ``graph``: ``"no_cse"`` (the simulator's
#: controller as built), ``"cse"`` (the previous default), ``"rewritten"``
#: (:func:`~wmr_symbolic.engines.codegen.fewer_operations`, the default).
BENCH_VARIANTS = {
    "no cse, -O2": ("no_cse", {}, ("-O2",), True, "step"),
    "cse, -O2 (previous default)": ("cse", {}, ("-O2",), True, "step"),
    "cse, -O3": ("cse", {}, ("-O3",), True, "step"),
    "cse, avoid_stack, -O2": ("cse", {"avoid_stack": True}, ("-O2",), True, "step"),
    "cse, monitor outputs NULL, -O2": ("cse", {}, ("-O2",), False, "step"),
    "rewritten, -O2 (default)": ("rewritten", {}, ("-O2",), True, "step"),
    "rewritten, -O3": ("rewritten", {}, ("-O3",), True, "step"),
    "rewritten, avoid_stack, -O2": ("rewritten", {"avoid_stack": True}, ("-O2",), True, "step"),
    "rewritten, monitor outputs NULL, -O2": ("rewritten", {}, ("-O2",), False, "step"),
    "rewritten, -O2 -fno-math-errno": ("rewritten", {}, ("-O2", "-fno-math-errno"), True,
                                       "step"),
    "rewritten, -O2 -march=native (this machine only, not portable)": (
        "rewritten", {}, ("-O2", "-march=native"), True, "step"),
    "guarded entry point (rewritten, -O2)": ("rewritten", {}, ("-O2",), True, "guarded"),
}


def bench_codegen_options(*, n_calls: int = 300_000, rounds: int = 7, variants=None,
                          config=None, loop=None, compiler: str = "cc") -> dict:
    """Time the C controller step for code-generation and compiler options, in one run.

    Every variant of :data:`BENCH_VARIANTS` (or the labels in ``variants``) is generated and
    compiled first; then ``rounds`` rounds run every harness once (``n_calls`` calls), so that
    a change of machine load affects all variants alike.  The table gives the median and the
    minimum over the rounds.  ``-march=native`` is measured for reference only: code built with
    it runs only on processors like this one.

    Parameters
    ----------
    n_calls : int
        Calls per harness run.
    rounds : int
        Runs of every harness.
    variants : sequence of str, optional
        Labels of :data:`BENCH_VARIANTS` (default: all).
    config, loop, compiler
        As in :func:`bench_codegen`.

    Returns
    -------
    dict
        ``{"rows": {label: {"ns_median", "ns_min", "instructions", "c_statements", "graph",
        "casadi_options", "flags", "monitor", "harness"}}, "n_calls", "rounds",
        "checksums_equal"}`` (``instructions``, ``c_statements``: of ``wmr_controller_step``, or
        of ``wmr_controller_update`` for the guarded harness); ``checksums_equal`` says whether
        all step harnesses of one graph printed the same checksum (the options do not change the
        results).
    """
    _check_count("n_calls", n_calls)
    _check_count("rounds", rounds)
    labels = list(BENCH_VARIANTS) if variants is None else list(variants)
    bad = [v for v in labels if v not in BENCH_VARIANTS]
    if bad or not labels:
        raise WMRInputError(f"variants: expected labels from {list(BENCH_VARIANTS)}, found "
                            f"{bad or 'none'}")
    if loop is None:
        loop = export_loop(config)
    ins = loop.controller.sx_in()
    graphs = {
        "no_cse": ca.Function("wmr_controller_step", ins, loop.controller.call(ins),
                              loop.controller.name_in(), loop.controller.name_out()),
        "cse": build_functions(loop=loop, rewrite=False)["wmr_controller_step"],
        "rewritten": build_functions(loop=loop)["wmr_controller_step"],
    }
    rows, exes, sums = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="wmr-bench-options-") as tmp:
        for i, label in enumerate(labels):
            graph, cg_opts, flags, monitor, harness = BENCH_VARIANTS[label]
            d = Path(tmp, f"v{i}")
            ops = None
            if harness == "guarded":
                ops = write_codegen(out_dir=d, loop=loop,
                                    variants={})["operations"]["wmr_controller_update"]
                src = d / "bench_guard.c"
                src.write_text(_bench_guard_source(repeats=1), encoding="utf-8")
                sources = [src, d / (BASENAME + ".c"), d / (GUARD_BASENAME + ".c")]
            else:
                codegen.generate_c({"wmr_controller_step": graphs[graph]}, out_dir=d,
                                   basename=BASENAME, prefix=PREFIX, inputs={"bench": label},
                                   casadi_options=cg_opts or None)
                src = d / "bench.c"
                src.write_text(_bench_source(function="wmr_controller_step", monitor=monitor,
                                             repeats=1), encoding="utf-8")
                sources = [src, d / (BASENAME + ".c")]
            exes[label] = _compile(sources, out_dir=d, name="bench", include=d,
                                   optimize=flags[0], extra=flags[1:], compiler=compiler)
            if ops is None:
                text = (d / (BASENAME + ".c")).read_text(encoding="utf-8")
                ops = {"instructions": int(graphs[graph].n_instructions()),
                       "c_statements": codegen.count_c_statements(text, "wmr_controller_step")}
            rows[label] = {"graph": graph, "casadi_options": dict(cg_opts), "flags": list(flags),
                           "monitor": monitor, "harness": harness, **ops, "ns": []}
        for _ in range(rounds):
            for label in labels:
                times, checksum = _time(exes[label], n_calls)
                rows[label]["ns"] += times
                if rows[label]["harness"] == "step":
                    sums.setdefault(rows[label]["graph"], set()).add(checksum)
    for row in rows.values():
        ns = row.pop("ns")
        row["ns_median"], row["ns_min"] = float(np.median(ns)), float(min(ns))
    return {"rows": rows, "n_calls": n_calls, "rounds": rounds,
            "checksums_equal": all(len(v) == 1 for v in sums.values())}
