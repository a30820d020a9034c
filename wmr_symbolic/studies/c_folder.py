"""The folder ``wmr codegen`` writes and the pure-C example in it.

:func:`write_codegen` writes the functions of :mod:`wmr_symbolic.studies.c_export` with
:func:`wmr_symbolic.engines.codegen.generate_c` as **one** C99 file pair ``wmr.c`` / ``wmr.h``
plus the manifest ``wmr.json`` (what the code is built from: :func:`codegen_inputs`), the
guarded entry points ``wmr_guard.c`` / ``wmr_guard.h`` (:func:`guard_source`), the C API
description ``README.md`` and a pure-C closed-loop example ``example/main.c``
(:func:`~wmr_symbolic.studies.c_example.example_source`) + ``Makefile``, all or nothing and
byte-identical for the same inputs.  The fixed text of those files (C, Makefile, Markdown) is
package data, ``wmr_symbolic/data/c/*.in`` with ``@key@`` placeholders that
:func:`~wmr_symbolic.studies.c_example.fill_template` fills; only what depends on the
functions or the configuration is written here and in :mod:`wmr_symbolic.studies.c_example`
(the example's sources, and :func:`build_example` / :func:`run_example`, which compile and run
it as its Makefile does; re-exported here).
Calling the guarded entry point from C is :mod:`wmr_symbolic.studies.c_guard`, timing the code
:mod:`wmr_symbolic.studies.bench_c`.

The guarded entry point
-----------------------
``wmr_guard.c`` is C written by this module (not by CasADi): for each controller configuration
``<prefix>`` (``wmr_``, and ``wmr_learned_`` with a ``learned`` variant) a function
``int <prefix>controller_guarded(const casadi_real* meas, const casadi_real* ref,
casadi_real* W, casadi_real* eta, casadi_real t, casadi_real dt, casadi_real* tau)`` that checks
its inputs, calls the generated ``<prefix>controller_update`` with stack work arrays, checks
det κ and the results, and only then writes the torque and the next state.  Its constants (the
torque bound and the κ margins of the configuration,
:func:`~wmr_symbolic.studies.c_guard.guard_settings`) are macros in ``wmr_guard.h``; the status
codes are
:data:`~wmr_symbolic.studies.c_guard.GUARD_STATUS`.
"""

from __future__ import annotations

import casadi as ca

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError, WMRTypeError
from wmr_symbolic.core.progress import check_progress, report
from wmr_symbolic.engines import codegen
from wmr_symbolic.studies.c_check import CHECK_SETTINGS, check_round_trip
from wmr_symbolic.studies.c_example import (  # noqa: F401 - part of this module's API
    _c,
    _numbers,
    _signals_text,
    build_example,
    build_guarded_example,
    example_scenario_source,
    example_source,
    fill_template,
    guarded_example_source,
    run_example,
    signals_source,
)
from wmr_symbolic.studies.c_export import (
    BASENAME,
    COMMAND,
    EXAMPLE_BASENAME,
    FUNCTION_OPTIONS,
    PREFIX,
    REWRITTEN,
    VARIANT_PREFIXES,
    build_functions,
    default_variants,
    export_config,
    export_loop,
    variant_configs,
    variant_loops,
)
from wmr_symbolic.studies.c_guard import (
    GUARD_BASENAME,
    GUARD_STATUS,
    GuardSettings,
    guard_settings,
    guard_signature,
)

__all__ = ["write_codegen", "codegen_inputs", "example_source", "example_scenario_source",
           "guarded_example_source", "signals_source", "guard_source", "fill_template",
           "build_example", "build_guarded_example", "run_example"]


# ----------------------------------------------------------------------------------------------
# generated text: templates (package data wmr_symbolic/data/c), README, example, guard
# ----------------------------------------------------------------------------------------------

def _macro(prefix: str, what: str) -> str:
    return prefix.upper() + what


def guard_source(updates, *, settings, labels, digest: str, command: str = COMMAND,
                 precision: str = "double") -> tuple:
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
    precision : {"double", "single"}
        ``"single"``: the text rewritten to float functions and literals
        (:func:`wmr_symbolic.engines.cfloat.single_precision_text`), for the single-precision
        ``wmr.c``.

    Returns
    -------
    (str, str)
        The ``.c`` and the ``.h`` text.
    """
    if precision not in codegen.PRECISIONS:
        raise WMRInputError(f"precision: expected one of {list(codegen.PRECISIONS)}, found "
                            f"{precision!r}")
    if set(updates) != set(settings) or set(updates) != set(labels):
        raise WMRInputError(f"settings, labels: expected the prefixes {sorted(updates)}, found "
                            f"{sorted(settings)} and {sorted(labels)}")
    width = max(len(c[0]) for c in GUARD_STATUS)
    status = "\n".join(f"#define {c[0]:<{width}} {c[1]}  /* {c[2]} */" for c in GUARD_STATUS)
    declarations, functions = [], []
    for prefix, update in updates.items():
        st = settings[prefix]
        if not isinstance(st, GuardSettings):
            raise WMRTypeError(f"settings[{prefix!r}]: expected GuardSettings, found "
                               f"{type(st).__name__}")
        params, inputs, states = guard_signature(update, prefix)
        fn, up = prefix + "controller_guarded", prefix + "controller_update"
        bound, kmar, dmar = (_macro(prefix, k) for k in
                             ("TORQUE_BOUND", "KAPPA_MARGIN", "DET_KAPPA_MARGIN"))
        nnz_out = {update.name_out(j): int(update.nnz_out(j)) for j in range(update.n_out())}
        declarations.append(
            f"\n/* {labels[prefix]} */\n"
            f"#define {bound} {_c(st.tau_bound)}  /* [N m] controller.torque_bound: "
            f"|tau_i| <= bound */\n"
            f"#define {kmar} {_c(st.kappa_margin)}  /* [m] controller.kappa_margin on "
            f"|e_p1 + L| */\n"
            f"#define {dmar} {_c(st.det_kappa_margin)}  /* = r^2 {kmar} / (2 b): "
            f"margin on |det kappa| */\n"
            f"WMR_GUARD_EXPORT int {fn}({params});\n")
        ptrs = [n for n, _, k in inputs if k != "scalar"] + ["tau"]
        # one sum of all inputs, written out (finite iff they all are, unless it overflows),
        # the exact per-value check only behind a sum that is not finite: see wmr_guard.c.in
        def terms(n, k):   # n[0] + ... + n[k-1], six to a line
            return "\n      + ".join(" + ".join(f"{n}[{i}]" for i in range(j, min(j + 6, k)))
                                     for j in range(0, k, 6))
        total = [terms(n, k) if kind != "scalar" else n for n, k, kind in inputs] + ["dt"]
        exact = [f"wmr_guard_finite({n}, {k})" if kind != "scalar" else f"isfinite({n})"
                 for n, k, kind in inputs] + ["isfinite(dt)"]
        outs = [("tau_new", nnz_out["tau"]), ("tau_raw", nnz_out["tau_raw"])] + [
            (n + "_next", nnz_out[n + "_next"]) for n in states]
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
        body += ["  casadi_real sum;  /* finite if every value it adds is finite */",
                 "  int i, mem, flag;",
                 "  if (tau == 0) return WMR_GUARD_BAD_ARGUMENT;",
                 f"  for (i = 0; i < {nnz_out['tau']}; ++i) tau[i] = 0.0;  /* the safe torque "
                 f"until the sample is accepted */",
                 "  if (" + " || ".join(f"{n} == 0" for n in ptrs[:-1]) + ") return "
                 "WMR_GUARD_BAD_ARGUMENT;",
                 "  sum = " + "\n      + ".join(total) + ";",
                 "  if (!isfinite(sum) && !(" + "\n      && ".join(exact) + "))",
                 "    return WMR_GUARD_NONFINITE_INPUT;",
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
                 "  sum = " + "\n      + ".join(terms(n, k) for n, k in outs) + ";",
                 "  if (!isfinite(sum) && !(" + "\n      && ".join(
                     f"wmr_guard_finite({n}, {k})" for n, k in outs) + "))",
                 "    return WMR_GUARD_NONFINITE_OUTPUT;"]
        for n in states:
            body.append(f"  for (i = 0; i < {nnz_out[n + '_next']}; ++i) {n}[i] = {n}_next[i];")
        body += ["  flag = WMR_GUARD_OK;",
                 f"  for (i = 0; i < {nnz_out['tau']}; ++i) {{",
                 "    tau[i] = tau_new[i];",
                 "    if (fabs(tau_raw[i]) > bound) flag = WMR_GUARD_SATURATED;",
                 "  }",
                 "  return flag;",
                 "}"]
        functions.append("\n".join(body))
    header = artifacts.commented_header(command, digest, "c")
    c = fill_template("wmr_guard.c.in", header=header, guard_basename=GUARD_BASENAME,
                      functions="\n".join(functions))
    h = fill_template("wmr_guard.h.in", header=header, basename=BASENAME, status_macros=status,
                      declarations="".join(declarations))
    if precision == "single":
        from wmr_symbolic.engines.cfloat import single_precision_text
        c, h = (single_precision_text(text)[0] for text in (c, h))
    return c, h


def _makefile(digest: str, command: str) -> str:
    return fill_template("example_Makefile.in",
                         header=artifacts.commented_header(command, digest, "hash"))


def _sig(entries) -> str:
    def one(e):
        r, c = e["shape"]
        return e["name"] + ("" if (r, c) == (1, 1) else f"[{r}]" if c == 1 else f"[{r}x{c}]")
    return ", ".join(one(e) for e in entries)


def _guard_readme(manifest: dict, cfg) -> str:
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
    return fill_template("README_guard.md.in", guard_basename=GUARD_BASENAME,
                         guarded_declarations=fns, update=first["update"], status_rows=status,
                         constant_rows="\n".join(consts), guarded=first["function"],
                         basename=BASENAME, w0=_numbers(cfg.W0),
                         dt=_c(cfg.dt), d_hat0_text=f"({_numbers(cfg.d_hat0)}) N m")


def _variants_readme(manifest: dict, cfg) -> str:
    variants = manifest["parameters"].get("variants", {})
    known = ", ".join(f"`{n}`: `{p}`" for n, p in VARIANT_PREFIXES.items())
    if not variants:
        return fill_template("README_one_configuration.md.in", prefix=PREFIX, prefixes=known,
                             preset=cfg.preset, scenario=cfg.name)
    rows = "\n".join(
        f"| `{name}` | `{v['prefix']}` | `{v['scenario']}` | "
        + ", ".join(f"`{v['prefix']}{f}`" for f in ("controller_step", "controller_update",
                                                     "controller_guarded")) + " |"
        for name, v in variants.items())
    return fill_template("README_variants.md.in", prefix=PREFIX, prefixes=known,
                         basename=BASENAME, variant_rows=rows, preset=cfg.preset,
                         scenario=cfg.name)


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
    return fill_template(
        "README.md.in", header=artifacts.commented_header(command, digest, "md"),
        casadi_version=ca.__version__, scenario=cfg.name, command=command, nominal_params=p,
        function_rows="\n".join(rows),
        rewritten=", ".join(f"`{n}`" for n in rewritten) or "(none)", entry_points=syms,
        guard_section=_guard_readme(manifest, cfg),
        variants_section=_variants_readme(manifest, cfg),
        t_final=f"{cfg.t_final:g}", rate_hz=f"{1 / cfg.dt:g}", signals_text=_signals_text(cfg),
        check_optimize=CHECK_SETTINGS["optimize"], check_samples=CHECK_SETTINGS["n_samples"],
        check_seed=CHECK_SETTINGS["seed"], check_rtol=f"{CHECK_SETTINGS['rtol']:g}")


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------

def codegen_inputs(config, *, variants=None, rewrite: bool = True) -> dict:
    """What the generated code is built from (recorded in the manifest and hashed).

    Parameters
    ----------
    config : wmr_symbolic.robot.scenarios.ScenarioConfig
    variants : dict of str to ScenarioConfig or WMRClosedLoop, optional
        As in :func:`~wmr_symbolic.studies.c_export.build_functions`.
    rewrite : bool
        As in :func:`~wmr_symbolic.studies.c_export.build_functions`.

    Returns
    -------
    dict
        ``scenario`` (name), ``nominal_params``, ``plant_params`` (dicts of numbers),
        ``controller`` (settings), ``signal_stages``, and the initial state / step of the
        scenario used by the example (``pose0``, ``wheel_speeds0``, ``W0``, ``d_hat0``, ``dt``,
        ``t_final``, ``reference``), ``guard``
        (:class:`~wmr_symbolic.studies.c_guard.GuardSettings` as a dict),
        ``rewritten`` (functions rewritten with ``fewer_operations``) and, with variants,
        ``variants`` (per variant: ``prefix``, ``scenario``, ``nominal_params``, ``controller``,
        ``guard``).
    """
    cfg = export_config(config)
    d = cfg.to_dict()
    configs = variant_configs(variants)
    prefixes = [PREFIX] + [VARIANT_PREFIXES[n] for n in configs]
    out = {"scenario": cfg.name, "nominal_params": cfg.params.as_dict(),
           "plant_params": cfg.plant_params.as_dict(), "controller": d["controller"],
           "reference": d["reference"], "disturbance": d["disturbance"],
           "pose0": list(cfg.pose0), "wheel_speeds0": list(cfg.wheel_speeds0),
           "W0": list(cfg.W0), "d_hat0": list(cfg.d_hat0), "dt": cfg.dt,
           "t_final": cfg.t_final, "signal_stages": ["t", "t + dt/2", "t + dt"],
           "jit": False, "function_options": dict(FUNCTION_OPTIONS),
           "guard": vars(guard_settings(cfg)).copy(),
           "rewritten": [p + f for p in prefixes for f in REWRITTEN] if rewrite else []}
    if configs:
        out["variants"] = {
            name: {"prefix": VARIANT_PREFIXES[name], "scenario": vc.name,
                   "nominal_params": vc.params.as_dict(), "controller": vc.to_dict()["controller"],
                   "guard": vars(guard_settings(vc)).copy()}
            for name, vc in configs.items()}
    return out


def write_codegen(*, out_dir="generated", config=None, loop=None, variants=None,
                  rewrite: bool = True, command: str = COMMAND, progress=None,
                  cache=None, check: bool = True) -> dict:
    """Write the generated C code, manifest, README and example into ``out_dir``.

    Files: ``wmr.c``, ``wmr.h``, ``wmr.json``, ``wmr_guard.c``, ``wmr_guard.h``, ``README.md``,
    ``example/main.c``, ``example/guarded.c``, ``example/scenario.h``, ``example/signals.c``,
    ``example/signals.h``, ``example/Makefile``.  All or nothing
    (:func:`wmr_symbolic.core.artifacts.staged_output`), and byte-identical when regenerated
    from the same inputs.  With ``check`` (default) the staged files are first compiled and
    compared with the in-memory functions
    (:func:`~wmr_symbolic.studies.c_check.check_round_trip`); a failing check raises and
    writes nothing.

    Parameters
    ----------
    out_dir : path-like
        Output folder (default ``generated``).
    config : wmr_symbolic.robot.scenarios.ScenarioConfig, optional
        Scenario of the primary (prefix ``wmr_``) controller, the plant and the examples
        (default ``line_nominal``; any reference and disturbance).  Ignored if ``loop`` is
        given.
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
        (:func:`wmr_symbolic.engines.sxrewrite.fewer_operations`, default).
    command : str
        Command recorded in the headers.
    progress : wmr_symbolic.core.progress.Reporter, optional
        Gets ``update(0, message)`` for status messages.
    cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Keep and reuse the rewritten controller graphs there
        (:func:`~wmr_symbolic.studies.c_export.rewritten`); the files do not depend on it.
    check : bool
        Run the round-trip check before anything is written (default).  ``False`` is for
        callers that compile and compare the code themselves (the benchmarks of
        :mod:`wmr_symbolic.studies.bench_c`).

    Returns
    -------
    dict
        The manifest (also written as ``wmr.json``), with ``files`` listing every written
        file, ``guard`` (per prefix: entry point, parameters, settings, macros),
        ``status_codes``, ``operations`` (per function: ``instructions`` of the CasADi
        function and ``c_statements`` of its generated body) and, with ``check``, ``check``
        (the report of :func:`~wmr_symbolic.studies.c_check.check_round_trip`; not in
        ``wmr.json``, whose bytes do not depend on the compiler).

    Raises
    ------
    wmr_symbolic.studies.c_check.CodegenCheckFailure
        The round-trip check failed (nothing is written).
    """
    if not isinstance(check, bool):
        raise WMRTypeError(f"check: expected True or False, found {check!r}")
    artifacts.probe_writable(out_dir)
    check_progress(progress)

    def say(msg):
        report(progress, 0, msg)
    if loop is None:
        say("building the closed loop (model derivation) ...")
        loop = export_loop(config)
    cfg = loop.config
    if variants is None:
        variants = default_variants(cfg)
    loops = variant_loops(variants)
    funcs = build_functions(loop=loop, variants=loops, rewrite=rewrite, cache=cache)
    inputs = codegen_inputs(cfg, variants=loops, rewrite=rewrite)
    configs = {PREFIX: (cfg.preset, cfg)}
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
            params, _, _ = guard_signature(update, p)
            manifest["guard"][p] = {
                "function": p + "controller_guarded", "update": p + "controller_update",
                "parameters": params, "label": labels[p], "settings": vars(settings[p]).copy(),
                "macros": {k: _macro(p, k.upper()) for k in
                           ("torque_bound", "kappa_margin", "det_kappa_margin")}}
        manifest["status_codes"] = {c[0]: {"value": c[1], "meaning": c[2]} for c in GUARD_STATUS}
        manifest["files"].update({"readme": "README.md", "example": "example/main.c",
                                  "guarded_example": "example/guarded.c",
                                  "example_scenario": "example/scenario.h",
                                  "example_signals_c": f"example/{EXAMPLE_BASENAME}.c",
                                  "example_signals_h": f"example/{EXAMPLE_BASENAME}.h",
                                  "makefile": "example/Makefile",
                                  "guard_c": GUARD_BASENAME + ".c",
                                  "guard_h": GUARD_BASENAME + ".h"})
        manifest["signal_stages"] = inputs["signal_stages"]
        # the critic's update interval per configuration, and its function where k > 1
        manifest["critic_interval"] = {
            p: {"interval": c.controller.critic_interval,
                "function": p + "critic_step" if p + "critic_step" in funcs else None}
            for p, (_, c) in configs.items()}
        sig_c, sig_h, sig_f = signals_source(loop=loop, digest=digest, command=command)
        stage.write_text(BASENAME + ".json", artifacts.json_text(manifest))
        stage.write_text(GUARD_BASENAME + ".c", guard_c)
        stage.write_text(GUARD_BASENAME + ".h", guard_h)
        stage.write_text("README.md", _readme(manifest, cfg, command))
        stage.write_text("example/main.c", example_source(loop=loop, digest=digest,
                                                          command=command))
        stage.write_text("example/guarded.c", guarded_example_source(loop=loop, digest=digest,
                                                                     command=command))
        stage.write_text("example/scenario.h", example_scenario_source(loop=loop, digest=digest,
                                                                       command=command))
        stage.write_text(f"example/{EXAMPLE_BASENAME}.c", sig_c)
        stage.write_text(f"example/{EXAMPLE_BASENAME}.h", sig_h)
        stage.write_text("example/Makefile", _makefile(digest, command))
        if check:
            say("checking the generated C (compiled against the in-memory functions) ...")
            manifest["check"] = check_round_trip(stage.root, funcs,
                                                 example_functions={sig_f.name(): sig_f})
    return manifest