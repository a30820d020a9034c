"""The single-precision functions on the host, through the double API.

:func:`double_wrapper_source` writes a C library whose functions take and return ``double``
(CasADi's signature) and call the float functions of a ``wmr codegen --precision single``
folder; :func:`load_float_controllers` compiles it for the host with the target's flags and
loads it as CasADi functions, so that the float controller can be compared with the double
one (:mod:`wmr_symbolic.studies.c_float`) and run in a closed loop
(:mod:`wmr_symbolic.studies.c_float_loop`).  The two closed-loop tables share the cases they
run (:func:`exported_cases`), the library they load (:func:`float_library`) and the row that
compares a float run with its double twin (:func:`precision_row`, :data:`LOOP_TARGETS`).
"""

from __future__ import annotations

from pathlib import Path

from wmr_symbolic.core.errors import WMRInputError

__all__ = ["LOOP_TARGETS", "double_wrapper_source", "load_float_controllers", "exported_cases",
           "float_library", "precision_row"]

#: Targets of a closed loop with the float controller against the same loop in double: the
#: same status, the running cost within this relative difference, the final tracking error
#: within this many metres.
LOOP_TARGETS = {"cost_rtol": 1e-3, "final_error_atol": 1e-4}


def _sparsity_array(n: int) -> str:
    """CasADi's compressed column storage of a dense n-by-1 column."""
    return ", ".join(str(v) for v in [n, 1, 0, n] + list(range(n)))


def double_wrapper_source(c_text: str, *, functions: dict) -> str:
    """C text of a library that calls single-precision functions through CasADi's double API.

    ``c_text`` (the single-precision ``wmr.c``) followed by, for each function, a wrapper
    ``<name>_double`` with CasADi's external API in double precision (``casadi_int`` of the
    Python build, ``long long``): each input is rounded to float (a null pointer is zeros),
    the float function is called, and each output is widened to double.  Loaded with
    :func:`casadi.external` (:func:`wmr_symbolic.engines.build.load_source`), the float
    controller can then drive the double plant of a CasADi graph.

    Parameters
    ----------
    c_text : str
        The single-precision C file (its ``casadi_real`` is ``float``, ``casadi_int`` ``int``).
    functions : dict of str to dict
        ``{C name: manifest entry}`` (dense column inputs and outputs; ``sz_*`` of the C code).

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
        out.append(f"  if ({name}(a, r, fiw, fw, 0) != 0) return 1;")
        pos = 0
        for j, n in enumerate(n_out):
            out.append(f"  if (res[{j}]) for (k = 0; k < {n}; ++k) res[{j}][k] = "
                       f"(double)y[{pos} + k];")
            pos += n
        out += ["  return 0;", "}", ""]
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


def float_library(folder, *, manifest, configs, build_cache=None) -> dict:
    """``controller_update`` and ``controller_step`` of every exported prefix
    (:func:`load_float_controllers`): one library for both closed-loop tables."""
    return load_float_controllers(folder, manifest=manifest, build_cache=build_cache,
                                  names=[p + s for p in configs
                                         for s in ("controller_update", "controller_step")])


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
