"""The single-precision functions on the host, through the double API.

:func:`double_wrapper_source` writes a C library whose functions take and return ``double``
(CasADi's signature) and call the float functions of a ``wmr codegen --precision single``
folder; :func:`load_float_controllers` compiles it for the host with the target's flags and
loads it as CasADi functions, so that the float controller can be compared with the double
one (:mod:`wmr_symbolic.studies.c_float`) and run in a closed loop
(:mod:`wmr_symbolic.studies.c_float_loop`).  The two closed-loop tables share the cases they
run (:func:`exported_cases`), the library they load
(:func:`~wmr_symbolic.studies.c_float_steps.float_library`) and the row that compares a float run
with its double twin (:func:`precision_row`, :data:`LOOP_TARGETS`).
"""

from __future__ import annotations

from pathlib import Path

from wmr_symbolic.core.errors import WMRInputError

__all__ = ["LOOP_TARGETS", "LOOP_STEPS", "double_wrapper_source", "load_float_controllers",
           "exported_cases", "load_library", "scenario_step",
           "run_step", "precision_row"]

#: Targets of a closed loop with the float controller against the same loop in double: the
#: same status, the running cost within this relative difference, the final tracking error
#: within this many metres.
LOOP_TARGETS = {"cost_rtol": 1e-3, "final_error_atol": 1e-4}


def _sparsity_array(n: int) -> str:
    """CasADi's compressed column storage of a dense n-by-1 column."""
    return ", ".join(str(v) for v in [n, 1, 0, n] + list(range(n)))


def double_wrapper_source(c_text: str, *, functions: dict, stub: bool = False) -> str:
    """C text of a library that calls single-precision functions through CasADi's double API.

    ``c_text`` (the single-precision ``wmr.c``) followed by, for each function, a wrapper
    ``<name>_double`` with CasADi's external API in double precision (``casadi_int`` of the
    Python build, ``long long``): each input is rounded to float (a null pointer is zeros),
    the float function is called, and each output is widened to double (``<name>_double_checkout``,
    ``_release``, ``_incref`` and ``_decref`` are CasADi's memory hooks, with nothing to do).
    Loaded with :func:`casadi.external` (:func:`wmr_symbolic.engines.build.load_source`), the
    float controller can then drive the double plant of a CasADi graph.

    Parameters
    ----------
    c_text : str
        The single-precision C file (its ``casadi_real`` is ``float``, ``casadi_int`` ``int``).
    functions : dict of str to dict
        ``{C name: manifest entry}`` (dense column inputs and outputs; ``sz_*`` of the C code).
    stub : bool
        Wrappers that do not call the float functions (they return 1; ``c_text`` may be
        empty): loaded, they are CasADi functions of the wrappers' names and sparsity, from
        which CasADi generates C that calls the real wrappers
        (:func:`~wmr_symbolic.studies.c_float_steps.library_source`).

    Returns
    -------
    str
    """
    out = [c_text, "", "/* double-precision CasADi API around the single-precision functions "
           "(wmr_symbolic.studies.c_float_host.double_wrapper_source) */"]
    for name, e in functions.items():
        ins, outs = e["inputs"], e["outputs"]
        for io in ins + outs:
            if not io["dense"] or io["shape"][1] != 1:
                raise WMRInputError(f"functions[{name!r}]: expected dense column inputs and "
                                    f"outputs, found {io['name']} {io['shape']}")
        w = f"{name}_double"
        n_in, n_out = [i["nnz"] for i in ins], [o["nnz"] for o in outs]
        out += [f"static const long long {w}_sp_in{i}[] = {{{_sparsity_array(n)}}};"
                for i, n in enumerate(n_in)]
        out += [f"static const long long {w}_sp_out{j}[] = {{{_sparsity_array(n)}}};"
                for j, n in enumerate(n_out)]
        out += [f"long long {w}_n_in(void) {{ return {len(ins)}; }}",
                f"long long {w}_n_out(void) {{ return {len(outs)}; }}",
                f"const long long* {w}_sparsity_in(long long i) {{",
                "  switch (i) {"]
        out += [f"    case {i}: return {w}_sp_in{i};" for i in range(len(ins))]
        out += ["    default: return 0;", "  }", "}",
                f"const long long* {w}_sparsity_out(long long i) {{", "  switch (i) {"]
        out += [f"    case {j}: return {w}_sp_out{j};" for j in range(len(outs))]
        out += ["    default: return 0;", "  }", "}",
                f"int {w}_work(long long* sz_arg, long long* sz_res, long long* sz_iw, "
                f"long long* sz_w) {{",
                f"  if (sz_arg) *sz_arg = {len(ins)};", f"  if (sz_res) *sz_res = {len(outs)};",
                "  if (sz_iw) *sz_iw = 0;", "  if (sz_w) *sz_w = 0;", "  return 0;", "}",
                f"int {w}(const double** arg, double** res, long long* iw, double* w, int mem) {{",
                f"  float x[{max(1, sum(n_in))}], y[{max(1, sum(n_out))}];",
                f"  const float* a[{max(1, e['sz_arg'])}];", f"  float* r[{max(1, e['sz_res'])}];",
                f"  int fiw[{max(1, e['sz_iw'])}];", f"  float fw[{max(1, e['sz_w'])}];",
                "  int k;", "  (void)iw; (void)w; (void)mem;"]
        pos = 0
        for i, n in enumerate(n_in):
            out.append(f"  for (k = 0; k < {n}; ++k) x[{pos} + k] = arg[{i}] ? "
                       f"(float)arg[{i}][k] : 0.0f;")
            out.append(f"  a[{i}] = x + {pos};")
            pos += n
        pos = 0
        for j, n in enumerate(n_out):
            out.append(f"  r[{j}] = y + {pos};")
            pos += n
        out.append("  (void)a; (void)r; (void)fiw; (void)fw; return 1;" if stub else
                   f"  if ({name}(a, r, fiw, fw, 0) != 0) return 1;")
        pos = 0
        for j, n in enumerate(n_out):
            out.append(f"  if (res[{j}]) for (k = 0; k < {n}; ++k) res[{j}][k] = "
                       f"(double)y[{pos} + k];")
            pos += n
        out += ["  return 0;", "}",
                # the memory hooks of CasADi's external API, so that CasADi's generated C can
                # call the wrapper as an external function (float_library's loop steps)
                f"int {w}_checkout(void) {{ return 0; }}",
                f"void {w}_release(int mem) {{ (void)mem; }}",
                f"void {w}_incref(void) {{ }}", f"void {w}_decref(void) {{ }}", ""]
    return "\n".join(out)


def load_float_controllers(folder, *, manifest, names, build_cache=None,
                           compiler: str = "cc") -> dict:
    """The float functions ``names`` of a single-precision folder as double-API CasADi
    functions (:func:`double_wrapper_source`), compiled for the host with the flags of the
    target (:data:`~wmr_symbolic.studies.c_target.TARGET_FLAGS`).

    Returns
    -------
    dict of str to casadi.Function
        ``{name: function}`` (the CasADi name is ``<name>_double``).
    """
    from wmr_symbolic.engines import build
    from wmr_symbolic.studies.c_target import TARGET_FLAGS
    if manifest.get("precision") != "single":
        raise WMRInputError(f"manifest: expected a single-precision manifest, found precision "
                            f"{manifest.get('precision')!r}")
    missing = [n for n in names if n not in manifest["functions"]]
    if missing:
        raise WMRInputError(f"names: expected functions of the manifest, found {missing}")
    text = (Path(folder) / manifest["files"]["c"]).read_text(encoding="utf-8")
    src = double_wrapper_source(text, functions={n: manifest["functions"][n] for n in names})
    loaded = build.load_source(src, names=[n + "_double" for n in names], name="wmr_float",
                               flags=TARGET_FLAGS, build_cache=build_cache, compiler=compiler)
    return {n: loaded[n + "_double"] for n in names}


def exported_cases(*, configs, scenarios=None):
    """The (scenario, preset) cases of a closed-loop table, checked against the export.

    Parameters
    ----------
    configs : dict of str to ScenarioConfig
        ``{prefix: exported configuration}`` (``"wmr_"``: paper, ``"wmr_learned_"``: learned).
    scenarios : sequence of str or ScenarioConfig, optional
        Built-in scenarios by name, or configurations (default all built-in scenarios).

    Returns
    -------
    list of (str, str, ScenarioConfig, ScenarioConfig)
        ``(label, prefix, exported, cfg)``: ``cfg`` is the scenario with the exported preset.

    Raises
    ------
    WMRInputError
        An unknown scenario name, or a scenario whose controller (nominal parameters and
        settings) is not the exported one.
    """
    from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig, with_preset
    names = list(BUILTIN) if scenarios is None else list(scenarios)
    unknown = [n for n in names if not isinstance(n, ScenarioConfig) and n not in BUILTIN]
    if unknown:
        raise WMRInputError(f"scenarios: expected built-in scenarios {list(BUILTIN)}, found "
                            f"{unknown}")
    cases = []
    for scen in names:
        for prefix, exported in configs.items():
            cfg = with_preset(scen if isinstance(scen, ScenarioConfig) else BUILTIN[scen],
                              exported.preset)
            label = cfg.name if isinstance(scen, ScenarioConfig) else scen
            if cfg.params != exported.params or cfg.controller != exported.controller:
                raise WMRInputError(f"scenario {label}, preset {exported.preset}: expected the "
                                    f"exported controller's parameters and settings, found "
                                    f"others (export this scenario's controller first)")
            cases.append((label, prefix, exported, cfg))
    return cases


def precision_row(*, label: str, preset: str, double, single, targets=LOOP_TARGETS) -> dict:
    """One row of a closed-loop table: a run with the float controller (``single``) against
    its double twin (``double``), both metric dicts of a
    :class:`~wmr_symbolic.robot.results.SimulationResult`.

    Returns
    -------
    dict
        ``scenario``, ``preset``, ``status`` and ``outcome`` (double, float), ``cost`` (double,
        float) and ``cost_rel``, ``final_error`` [m] (double, float) and ``final_error_diff``,
        and ``met`` (``targets``).
    """
    md, mf = double, single
    cost_rel = abs(mf["running_cost"] - md["running_cost"]) / abs(md["running_cost"])
    diff = abs(mf["final_error"] - md["final_error"])
    return {"scenario": label, "preset": preset,
            "status": (md["status"], mf["status"]), "outcome": (md["outcome"], mf["outcome"]),
            "cost": (md["running_cost"], mf["running_cost"]), "cost_rel": cost_rel,
            "final_error": (md["final_error"], mf["final_error"]), "final_error_diff": diff,
            "met": bool(md["outcome"] == mf["outcome"] and md["status"] == mf["status"]
                        and cost_rel <= targets["cost_rtol"]
                        and diff <= targets["final_error_atol"])}


# ----------------------------------------------------------------------------------------------
# the library of the closed loops in float: the wrappers and the loop steps, compiled together
# ----------------------------------------------------------------------------------------------

#: The loop steps of :func:`~wmr_symbolic.studies.c_float_steps.float_library` per exported
#: prefix (after the prefix): the float ``controller_step`` in the simulator's RK4
#: (:func:`~wmr_symbolic.studies.c_float_steps.rk4_generic_step`), the float
#: ``controller_update`` once per sample and the same sample with the double functions
#: (:func:`~wmr_symbolic.studies.c_float_steps.sampled_generic_step`).
LOOP_STEPS = ("float_rk4_step", "float_sampled_step", "double_sampled_step")
#: Entries of the exogenous signals ``(ref 6, slip_rate 3, slip_acc 3, tau_d 2)`` at one time.
SIGNAL_SIZES = (6, 3, 3, 2)
#: The signals input of a loop step: the signals at ``t``, ``t + dt/2`` and ``t + dt``.
SIGNALS_NNZ = 3 * sum(SIGNAL_SIZES)


def loop_flags() -> tuple:
    """Flags of :func:`~wmr_symbolic.studies.c_float_steps.float_library`'s library: the
    optimisation and floating-point flags of the target
    (:data:`~wmr_symbolic.studies.c_target.TARGET_FLAGS` without its warnings, which do not
    change the code: CasADi's double C of the loop steps is not written for
    ``-Wunsuffixed-float-constants``; the float folder is compiled with all of them by the
    error table's program and the tests)."""
    from wmr_symbolic.studies.c_target import TARGET_FLAGS
    return tuple(f for f in TARGET_FLAGS if not f.startswith("-W"))


def stage_signals(sig) -> list:
    """The signals input of a loop step (``SIGNALS_NNZ``) as three tuples ``(ref, slip_rate,
    slip_acc, tau_d)``: at ``t``, ``t + dt/2``, ``t + dt``."""
    out, pos = [], 0
    for _ in range(3):
        parts = []
        for n in SIGNAL_SIZES:
            parts.append(sig[pos:pos + n])
            pos += n
        out.append(tuple(parts))
    return out


def scenario_step(loop, generic):
    """A loop step of one scenario from a loop step of its preset.

    ``generic(z, t, dt, p_plant, signals[, update])`` (a step of :data:`LOOP_STEPS`, compiled
    or not) with the plant parameters of ``loop.config`` and its signals
    (``loop.fns.signals``) at ``t``, ``t + dt/2``, ``t + dt``: ``closed_loop_step(z, t, dt
    [, update]) -> (z_next, monitor)`` (MX), the signature of ``loop.fns.step``."""
    import casadi as ca
    z, t, dt = ca.MX.sym("z", loop.layout.nz), ca.MX.sym("t"), ca.MX.sym("dt")
    sig = ca.vertcat(*[ca.vertcat(*loop.fns.signals(s)) for s in (t, t + dt / 2, t + dt)])
    ins, names = [z, t, dt], ["z", "t", "dt"]
    if generic.n_in() == 6:
        ins.append(ca.MX.sym("update"))
        names.append("update")
    out = generic(*ins[:3], ca.DM(loop.config.plant_params.vector()), sig, *ins[3:])
    return ca.Function("closed_loop_step", ins, list(out), names, ["z_next", "monitor"])


def run_step(loop, generic, *, method: str):
    """The scenario of ``loop`` (``loop.z0()`` at t = 0, its steps) run by
    :func:`scenario_step` of ``generic``: a :class:`~wmr_symbolic.robot.results.
    SimulationResult` whose method is ``method``."""
    import copy

    from wmr_symbolic.robot.closedloop import StepFunctions
    from wmr_symbolic.robot.results import SimulationResult
    other = copy.copy(loop)
    other.__dict__.pop("horizon", None)
    other.fns = StepFunctions(rhs=loop.fns.rhs, signals=loop.fns.signals,
                              step=scenario_step(loop, generic))
    Z, MON, _ = other.trajectory()
    return SimulationResult.from_run(loop=other, Z=Z, MON=MON, wall_time=0.0, method=method)


def load_library(library, *, build_cache=None, compiler: str = "cc") -> dict:
    """The functions of :func:`~wmr_symbolic.studies.c_float_steps.library_source`'s text,
    compiled with :func:`loop_flags`: ``{name: casadi.Function}`` (the wrappers under the float
    function's name, the loop steps under theirs)."""
    from wmr_symbolic.engines import build
    loaded = build.load_source(library["source"], names=library["names"], name="wmr_float",
                               flags=loop_flags(), build_cache=build_cache, compiler=compiler)
    return {(n[:-len("_double")] if n.endswith("_double") else n): f
            for n, f in loaded.items()}
