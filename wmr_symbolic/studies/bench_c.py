"""Speed figures of the generated C code (``wmr bench``; run-dependent, not committed).

:func:`bench_codegen` times the generated controller step in C and the same function called
from Python, :func:`bench_codegen_options` compares code-generation and compiler options
(:data:`BENCH_VARIANTS`) in one run.  Both generate the code into a temporary folder with
:func:`wmr_symbolic.studies.c_folder.write_codegen` and compile small C timing harnesses around
it.  The runner is :mod:`wmr_symbolic.studies.bench`.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.engines import build, codegen
from wmr_symbolic.studies.c_export import BASENAME, PREFIX, build_functions, export_loop
from wmr_symbolic.studies.c_folder import write_codegen
from wmr_symbolic.studies.c_guard import GUARD_BASENAME

__all__ = ["bench_codegen", "bench_codegen_options", "BENCH_VARIANTS",
           "GUARDED_OVER_STEP_TARGET", "DESIGNED_STEP_TARGET_NS"]

#: Target of the guarded entry point's time over the plain step's in one run: checking the
#: inputs and outputs for finiteness, det κ, the saturation and the Euler step should cost a
#: fraction of the step, not double it.
GUARDED_OVER_STEP_TARGET = 1.3


def _bench_source(*, function: str, W0, monitor: bool = True) -> str:
    """C harness of a controller step ``(meas, ref, W, eta, t) -> (tau, W_dot, eta_dot, u_r,
    d_hat, x)`` at fixed inputs with the weights ``W0``; ``monitor = False`` passes NULL for the
    monitor outputs (u_r, d_hat, x), so that the step need not compute them.  The checksum is
    that of every step harness, ``tau[0] + W_dot[0] + eta_dot[1]``."""
    mon = 2 if monitor else None
    return _bench_function_source(
        function=function, vary="meas", inputs=_step_inputs(W0),
        outputs={"tau": 2, "W_dot": len(W0), "eta_dot": 2, "u_r": mon, "d_hat": mon,
                 "x": 4 if monitor else None},
        checksum=("tau[0]", "W_dot[0]", "eta_dot[1]"))


def _step_inputs(W0, last=("t", 0.0)) -> dict:
    """The fixed inputs of the controller harnesses (an operating point of line_nominal)."""
    return {"meas": [-0.05, 0.03, 0.1, 0.4, 0.02, 0.05, 3.0, 3.2],
            "ref": [0.0, 0.0, 0.5, 0.0, 0.0, 0.0], "W": list(W0), "eta": [0.1, -0.1],
            last[0]: [last[1]]}


def _c_array(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}"


def _bench_function_source(*, function: str, inputs: dict, outputs: dict, vary: str,
                           checksum=None, repeats: int = 1) -> str:
    """C harness of any generated ``function``: its inputs (name -> values, in the function's
    order) and outputs (name -> size, or None for an output not computed: NULL), timed over
    ``n`` calls per repetition.  ``vary`` is the input whose first entry changes slightly every
    call (so that nothing is hoisted out of the loop) and an input ``t`` is the time of the
    call, ``1e-3 k``; the checksum adds the entries ``checksum`` (C expressions such as
    ``"tau[0]"``; default the first entry of every computed output)."""
    computed = [n for n, k in outputs.items() if k is not None]
    decl_in = "\n".join(f"  casadi_real {n}[{len(v)}] = {_c_array(v)};"
                         for n, v in inputs.items())
    decl_out = "\n".join(f"  casadi_real {n}[{max(int(outputs[n]), 1)}];" for n in computed)
    set_args = " ".join(f"arg[{i}] = {n};" for i, n in enumerate(inputs))
    set_res = " ".join(f"res[{i}] = {n if outputs[n] is not None else 0};"
                       for i, n in enumerate(outputs))
    acc = " + ".join(checksum or [f"{n}[0]" for n in computed])
    v0 = float(inputs[vary][0])
    time = "t[0] = 1e-3 * (double)k;\n      " if "t" in inputs else ""
    return f"""/* Timing harness of {function} (wmr_symbolic.studies.bench_c). */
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
{decl_in}
{decl_out}
  double t0, t1, acc = 0.0;
  long n = argc > 1 ? atol(argv[1]) : 1000000L, k;
  int mem, rep;
  {set_args}
  {set_res}
  {function}_incref();
  mem = {function}_checkout();
  for (rep = 0; rep < {repeats}; ++rep) {{
    t0 = now();
    for (k = 0; k < n; ++k) {{
      {time}{vary}[0] = {v0!r} + 1e-9 * (double)(k & 1023);
      if ({function}(arg, res, iw, w, mem)) return 1;
      acc += {acc};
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
    return f"""/* Timing harness of wmr_controller_guarded (wmr_symbolic.studies.bench_c). */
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
    cmd = [compiler, *build.DEFAULT_FLAGS, optimize, *extra, "-I", str(include), "-o",
           str(exe), *(str(x) for x in sources), "-lm"]
    build.run_compiler(cmd, what=f"compiling the timing harness {name}")
    return exe


def _time(exe, n_calls: int) -> tuple:
    run = build.run_compiler([exe, n_calls], what=f"running the timing harness {Path(exe).name}")
    v = run.stdout.split()
    return [float(x) for x in v[:-2]], float(v[-1])


def _check_count(name, v):
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise WMRInputError(f"{name}: expected an integer >= 1, found {v!r}")


def bench_codegen(*, n_calls: int = 1_000_000, n_python_calls: int = 5000, repeats: int = 5,
                  config=None, loop=None, compiler: str = "cc") -> dict:
    """Time the generated controller step in C and the same function called from Python.

    In one run: builds the functions (``jit=False``), generates the C code into a temporary
    folder (:func:`~wmr_symbolic.studies.c_folder.write_codegen`, the default options),
    compiles it as a shared library (``-O2``, timed) and with C timing harnesses (``-O2``) that
    call ``wmr_controller_step``, ``wmr_controller_update`` and ``wmr_controller_guarded``
    ``n_calls`` times per repetition (the three in turn, one repetition per process, so that
    their ratios are of the same machine load), and calls the in-memory CasADi function
    (virtual machine) and the compiled one (``casadi.external``) from Python
    ``n_python_calls`` times each.  :func:`bench_codegen_options` compares options.

    The guarded entry point costs the update (what it evaluates: the step's torque and rates,
    the saturation, the observer rate of the applied torque, the Euler step and det κ) plus
    its checks; ``c_update_ns_per_call`` separates the two.

    Parameters
    ----------
    n_calls : int
        Calls in the C timing loop (per repetition).
    n_python_calls : int
        Calls from Python.
    repeats : int
        Repetitions of each C timing loop (one process each).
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
        ``c_ns_repeats`` (all), ``c_update_ns_per_call`` (``wmr_controller_update``, median),
        ``c_guarded_ns_per_call`` (``wmr_controller_guarded``, median),
        ``c_guarded_over_step`` (the ratio of the two medians), ``c_update_ns_min``,
        ``c_guarded_ns_min`` and ``c_guarded_over_step_min`` (the same from the fastest
        repetition of each: the repetitions alternate between the three harnesses, so a
        change of machine load moves the medians apart while the minima stay those of the
        least disturbed runs) and
        ``c_guarded_over_step_target`` (:data:`GUARDED_OVER_STEP_TARGET`),
        ``c_instructions`` (operations of ``wmr_controller_step``: CasADi instructions),
        ``c_statements`` (statements of its generated C body), ``python_ns_per_call``
        (in-memory ``casadi.Function`` from Python), ``python_external_ns_per_call`` (compiled
        code via ``casadi.external`` from Python), ``build_s`` (closed loop construction,
        ``None`` if ``loop`` was given), ``codegen_s`` (C generation, all files),
        ``compile_s`` (``wmr.c`` to a shared library, ``-O2``), ``n_calls``,
        ``n_python_calls``, ``repeats``, ``c_checksum``, ``target_ns`` (the target time of one
        controller step in C [ns]).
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
        # the paper step only; the generation time, without the round-trip check (the
        # benchmark compiles the code itself)
        manifest = write_codegen(out_dir=gen, loop=loop, variants={}, check=False)
        codegen_s = time.perf_counter() - t0
        designed = _bench_designed(loop, Path(tmp, "designed"), n_calls=n_calls,
                                   repeats=repeats, compiler=compiler)
        t0 = time.perf_counter()
        so = build.compile_shared(gen / (BASENAME + ".c"), out_dir=Path(tmp, "lib"),
                                    compiler=compiler)
        compile_s = time.perf_counter() - t0
        # one repetition per process, the three harnesses in turn (a change of machine load
        # affects all three alike: the ratios are of the same run)
        Path(tmp, "bench.c").write_text(
            _bench_source(function="wmr_controller_step", W0=loop.config.W0), encoding="utf-8")
        # the update (what the guarded entry point evaluates; dt = 0, every output computed,
        # the state not fed back, as in the step's harness)
        n_w = loop.layout.n_weights
        Path(tmp, "bench_update.c").write_text(_bench_function_source(
            function="wmr_controller_update", vary="meas",
            inputs={**_step_inputs(loop.config.W0), "dt": [0.0], "tau_bound": [100.0]},
            outputs={"tau": 2, "W_next": n_w, "eta_next": 2, "tau_raw": 2, "det_kappa": 1}),
            encoding="utf-8")
        Path(tmp, "bench_guard.c").write_text(_bench_guard_source(repeats=1), encoding="utf-8")
        exe = _compile([Path(tmp, "bench.c"), gen / (BASENAME + ".c")], out_dir=tmp,
                       name="bench", include=gen, optimize="-O2", compiler=compiler)
        exe_u = _compile([Path(tmp, "bench_update.c"), gen / (BASENAME + ".c")], out_dir=tmp,
                         name="bench_update", include=gen, optimize="-O2", compiler=compiler)
        exe_g = _compile([Path(tmp, "bench_guard.c"), gen / (BASENAME + ".c"),
                          gen / (GUARD_BASENAME + ".c")], out_dir=tmp, name="bench_guard",
                         include=gen, optimize="-O2", compiler=compiler)
        times, times_u, times_g, sums = [], [], [], set()
        for _ in range(repeats):
            for out, e in ((times, exe), (times_u, exe_u), (times_g, exe_g)):
                t_run, checksum = _time(e, n_calls)
                out += t_run
                if e is exe:
                    sums.add(checksum)
        if len(sums) != 1:
            raise codegen.CodegenError(f"bench: expected the same checksum in every run of the "
                                       f"step harness, found {sorted(sums)}")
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
    step, guarded = float(np.median(times)), float(np.median(times_g))
    return {"c_ns_per_call": step, "c_ns_min": float(min(times)),
            "c_ns_repeats": times, "c_update_ns_per_call": float(np.median(times_u)),
            "c_guarded_ns_per_call": guarded, "c_guarded_over_step": guarded / step,
            "c_update_ns_min": float(min(times_u)), "c_guarded_ns_min": float(min(times_g)),
            "c_guarded_over_step_min": float(min(times_g)) / float(min(times)),
            "c_guarded_over_step_target": GUARDED_OVER_STEP_TARGET,
            "c_instructions": ops["instructions"], "c_statements": ops["c_statements"],
            **py, "build_s": build_s, "codegen_s": codegen_s, "compile_s": compile_s,
            "n_calls": n_calls, "n_python_calls": n_python_calls, "repeats": repeats,
            "c_checksum": checksum, "target_ns": 60.0,
            "designed": {**designed, "step_over_paper_step":
                         designed["c_step_ns_per_call"] / step,
                         "target_step_ns": DESIGNED_STEP_TARGET_NS}}


#: Target of the ``designed`` preset's C controller step [ns] (the policy of its 65-weight
#: critic with W held, the measurement and the observer; its critic step runs every
#: ``critic_interval``-th sample and is timed apart).
DESIGNED_STEP_TARGET_NS = 300.0


def _bench_designed(loop, folder, *, n_calls, repeats, compiler) -> dict:
    """C time of the ``designed`` preset's controller step and critic step (generated into
    ``folder`` as the variant ``wmr codegen`` exports), timed by the same harness pattern as
    the paper's step, the two in turn."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import with_preset
    from wmr_symbolic.studies.c_export import VARIANT_PREFIXES
    cfg = with_preset(loop.config, "designed")
    dloop = WMRClosedLoop(cfg, jit=False)
    prefix = VARIANT_PREFIXES["designed"]
    write_codegen(out_dir=folder, loop=loop, variants={"designed": dloop}, check=False)
    W0 = list(cfg.W0)
    harnesses = {}
    for fn, f, last in ((prefix + "controller_step", dloop.controller, ("t", 0.0)),
                        (prefix + "critic_step", dloop.critic_step,
                         ("h", cfg.controller.critic_interval * cfg.dt))):
        if f is None:
            raise codegen.CodegenError(f"bench: expected {fn} in the designed preset's export "
                                       f"(a multi-rate critic), found none")
        inputs = _step_inputs(W0, last)
        if list(f.name_in()) != list(inputs):
            raise codegen.CodegenError(f"bench: expected the inputs {list(inputs)} of {fn}, "
                                       f"found {list(f.name_in())}")
        outputs = {n: f.numel_out(i) for i, n in enumerate(f.name_out())}
        src = Path(folder, f"bench_{fn}.c")
        src.write_text(_bench_function_source(function=fn, inputs=inputs, outputs=outputs,
                                              vary="meas"), encoding="utf-8")
        harnesses[fn] = _compile([src, Path(folder, BASENAME + ".c")], out_dir=folder,
                                 name=f"bench_{fn}", include=folder, optimize="-O2",
                                 compiler=compiler)
    times = {fn: [] for fn in harnesses}
    # the critic step is ~30x the controller step: fewer calls for a similar time per repetition
    calls = {prefix + "controller_step": n_calls, prefix + "critic_step": max(1, n_calls // 30)}
    for _ in range(repeats):
        for fn, exe in harnesses.items():
            times[fn] += _time(exe, calls[fn])[0]
    step = float(np.median(times[prefix + "controller_step"]))
    critic = float(np.median(times[prefix + "critic_step"]))
    k = cfg.controller.critic_interval
    return {"n_weights": len(W0), "critic_interval": k, "c_step_ns_per_call": step,
            "c_critic_step_ns_per_call": critic,
            "c_ns_per_sample_mean": step + critic / k}


#: The variants of :func:`bench_codegen_options`: label -> (graph, CasADi options, compiler
#: flags, monitor outputs computed, harness).  ``graph``: ``"no_cse"`` (the simulator's
#: controller as built), ``"cse"`` (the previous default), ``"rewritten"``
#: (:func:`~wmr_symbolic.engines.sxrewrite.fewer_operations`, the default).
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
                ops = write_codegen(out_dir=d, loop=loop, variants={},
                                    check=False)["operations"]["wmr_controller_update"]
                src = d / "bench_guard.c"
                src.write_text(_bench_guard_source(repeats=1), encoding="utf-8")
                sources = [src, d / (BASENAME + ".c"), d / (GUARD_BASENAME + ".c")]
            else:
                codegen.generate_c({"wmr_controller_step": graphs[graph]}, out_dir=d,
                                   basename=BASENAME, prefix=PREFIX, inputs={"bench": label},
                                   casadi_options=cg_opts or None)
                src = d / "bench.c"
                src.write_text(_bench_source(function="wmr_controller_step", W0=loop.config.W0,
                                             monitor=monitor), encoding="utf-8")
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
