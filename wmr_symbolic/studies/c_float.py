"""The single-precision C export (``wmr codegen --precision single``) and its check on the host.

:func:`write_codegen_single` writes the same functions as
:func:`wmr_symbolic.studies.c_folder.write_codegen` in single precision
(:func:`wmr_symbolic.engines.codegen.generate_c` with ``precision="single"``: float data, float
math functions and literals, 32-bit ``casadi_int``), with the guarded entry points in float,
into its own folder (``generated/float``: ``wmr.c``, ``wmr.h``, ``wmr.json``, ``wmr_guard.c``,
``wmr_guard.h``).  The double folder stays what it was, byte for byte: the two precisions are
two folders with the same file names and the same API, so a project compiles one or the other
(a Cortex-M4F the float one) without renaming anything.

The regularisation floor of the learned critic's Gauss-Newton step (the smallest normal double
in the graph, 0 in float) is written as its single-precision value
(:data:`wmr_symbolic.engines.extrapolation.REGULARIZATION_FLOORS`); any other constant that
does not exist in float stops the export.

:func:`float_errors` compares the float build (compiled for the host with the flags of the
target, :data:`~wmr_symbolic.studies.c_target.TARGET_FLAGS`, and evaluated by the program of
:func:`~wmr_symbolic.studies.c_target.target_program_source`) with the in-memory double
functions on the same (float-rounded) inputs: per function and output the median, 99th
percentile and maximum of ``|a - b| / max(1, |b|)``, with the samples near the singular set
(``|det κ| < 10 × det_kappa_margin``) reported apart.

:func:`closed_loop_table` evaluates the float ``controller_step`` inside the simulator's RK4
(``W``, ``eta`` integrated in double; a multi-rate critic's W advanced by the float
``critic_step``);
:func:`wmr_symbolic.studies.c_float_loop.sampled_table` runs the float ``controller_update``
(and ``critic_step``) once per sample as on the chip (torque held, float ``W``, ``eta``
carried).  Both run compiled: the float functions and the loop steps around them (the double
plant, the cost, the integration) are one library
(:func:`~wmr_symbolic.studies.c_float_steps.float_library`) with the plant parameters and the
signals as inputs, so that one build serves every scenario.

The README's checks are independent: with ``workers > 1`` the closed loops of every (scenario,
preset) case (both rows, sharing the simulator's double run) run in forked processes while
this one compiles and runs the programs (the errors' host program, the Cortex-M4F report).
The float library is compiled once, before the workers fork (a worker loads it from the
build cache or inherits it), and ``wmr.c`` once for every host program (one object).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from wmr_symbolic.core import artifacts
from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.core.progress import check_progress, report
from wmr_symbolic.engines import codegen
from wmr_symbolic.engines.cfloat import float_literal
from wmr_symbolic.engines.extrapolation import REGULARIZATION_FLOORS
from wmr_symbolic.studies.c_export import (
    BASENAME,
    COMMAND,
    INPUT_RANGES,
    PREFIX,
    VARIANT_PREFIXES,
    _canonical,
    build_functions,
    default_variants,
    export_loop,
    variant_loops,
)
from wmr_symbolic.studies.c_float_host import (
    LOOP_TARGETS,
    exported_cases,
    load_library,
    precision_row,
)
from wmr_symbolic.studies.c_float_steps import float_library, library_source, rk4_generic_step
from wmr_symbolic.studies.c_folder import codegen_inputs, guard_source
from wmr_symbolic.studies.c_guard import GUARD_BASENAME, guard_settings, guard_signature

__all__ = ["FLOORS", "write_codegen_single", "float_errors", "closed_loop_table",
           "closed_loop_row", "SINGULAR_FACTOR"]

#: The double constants of the exported graphs that have no float, with their float values.
FLOORS = {REGULARIZATION_FLOORS["double"]: REGULARIZATION_FLOORS["single"]}
#: Samples with ``|det κ| < SINGULAR_FACTOR × det_kappa_margin`` are "near the singular set".
SINGULAR_FACTOR = 10.0


def write_codegen_single(*, out_dir="generated/float", config=None, loop=None, variants=None,
                         command: str = COMMAND + " --precision single", progress=None,
                         cache=None, readme: bool = True, cortex_m4f: bool = False,
                         workers: int = 1) -> dict:
    """Write the single-precision C code and guarded entry points into ``out_dir``.

    Files: ``wmr.c``, ``wmr.h``, ``wmr.json`` (``precision: "single"``), ``wmr_guard.c``,
    ``wmr_guard.h``, ``example/control_loop.c`` and (``readme``) ``README.md``; all or nothing,
    byte-identical for the same inputs (and tools).  Parameters as in
    :func:`wmr_symbolic.studies.c_folder.write_codegen`, and:

    readme : bool
        Write ``README.md`` with the float-against-double error table and the closed loop in
        float (:func:`float_errors`, :func:`closed_loop_table`, and the loop sampled as on the
        chip, :func:`wmr_symbolic.studies.c_float_loop.sampled_table`; deterministic: seeded
        inputs, no timing).
    cortex_m4f : bool
        Also cross-compile for the Cortex-M4F and run on QEMU
        (:func:`wmr_symbolic.studies.c_target.target_report`: sizes, stack, instructions per
        call under ``-icount``) and write them into the README; needs ``arm-none-eabi-gcc``
        and ``qemu-system-arm`` (a :class:`~wmr_symbolic.engines.build.CompileError` naming
        them when missing, before anything is written).  Without it the README says how to
        measure them.
    workers : int
        Forked processes (POSIX) at most for the README's closed loops (one task per scenario
        and preset) while this process compiles and runs the programs of the errors and the
        Cortex-M4F report; 1: everything in this process, one after the other (the README
        does not depend on ``workers``).

    Returns
    -------
    dict
        The manifest (also written as ``wmr.json``).
    """
    artifacts.probe_writable(out_dir)
    check_progress(progress)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise WMRInputError(f"workers: expected an integer >= 1, found {workers!r}")
    if cortex_m4f:
        from wmr_symbolic.studies import c_target
        if c_target.missing_tools():
            raise codegen.CompileError(f"--cortex-m4f: expected {c_target.missing_tools()} on "
                                       f"PATH (Debian packages gcc-arm-none-eabi, "
                                       f"libnewlib-arm-none-eabi, qemu-system-arm), found them "
                                       f"missing")
    if loop is None:
        report(progress, 0, "building the closed loop (model derivation) ...")
        from wmr_symbolic.robot.model import build_model
        build_model(cache=cache)   # the derived model from the build cache, if it holds it
        loop = export_loop(config)
    cfg = loop.config
    if variants is None:
        variants = default_variants(cfg)
    loops = variant_loops(variants)
    funcs = build_functions(loop=loop, variants=loops, cache=cache)
    inputs = codegen_inputs(cfg, variants=loops)
    configs = {PREFIX: (cfg.preset, cfg)}
    configs.update({VARIANT_PREFIXES[n]: (n, vl.config) for n, vl in loops.items()})
    report(progress, 0, "generating single-precision C code ...")
    with artifacts.staged_output(out_dir) as stage:
        manifest = codegen.generate_c(funcs, out_dir=stage, basename=BASENAME, prefix=PREFIX,
                                      command=command, inputs=inputs, precision="single",
                                      floors=FLOORS)
        digest = manifest["inputs_sha256"]
        updates = {p: funcs[p + "controller_update"] for p in configs}
        settings = {p: guard_settings(c) for p, (_, c) in configs.items()}
        labels = {p: f"configuration \"{n}\" (scenario {c.name}, prefix {p}, single precision)"
                  for p, (n, c) in configs.items()}
        guard_c, guard_h = guard_source(updates, settings=settings, labels=labels,
                                        digest=digest, command=command, precision="single")
        manifest["parameters"] = inputs
        manifest["guard"] = {p: {"function": p + "controller_guarded",
                                 "update": p + "controller_update",
                                 "parameters": guard_signature(u, p)[0]}
                             for p, u in updates.items()}
        manifest["files"].update({"guard_c": GUARD_BASENAME + ".c",
                                  "guard_h": GUARD_BASENAME + ".h"})
        stage.write_text(BASENAME + ".json", artifacts.json_text(manifest))
        stage.write_text(GUARD_BASENAME + ".c", guard_c)
        stage.write_text(GUARD_BASENAME + ".h", guard_h)
        from wmr_symbolic.studies.c_folder import fill_template
        from wmr_symbolic.studies.c_target import ARM_FLAGS
        stage.write_text("example/control_loop.c", fill_template(
            "example_control_loop.c.in", header=artifacts.commented_header(command, digest, "c"),
            rate_hz=f"{1 / cfg.dt:g}", arm_flags=" ".join(ARM_FLAGS),
            w0=", ".join(float_literal(v) for v in cfg.W0), dt=float_literal(cfg.dt),
            n_weights=len(cfg.W0)))
        if readme:
            stage.write_text("README.md", _readme(stage.root, manifest, funcs, configs, cfg,
                                                  command=command, cache=cache,
                                                  cortex_m4f=cortex_m4f, progress=progress,
                                                  workers=workers))
    manifest["_functions"] = funcs
    return manifest


# ----------------------------------------------------------------------------------------------
# float against double on the host
# ----------------------------------------------------------------------------------------------

def _samples(f, name: str, n: int, rng, wide: bool) -> list:
    """``n`` input sets of ``f`` (per-row ranges of INPUT_RANGES), rounded to float; ``wide``
    widens the reference ahead of the robot so that some samples come near det κ = 0."""
    spec = dict(INPUT_RANGES.get(name, INPUT_RANGES.get(_canonical(name), {})))
    if wide and "ref" in spec:
        spec["ref"] = [(-0.05, 0.35)] + list(spec["ref"][1:])
    out = []
    for i in range(f.n_in()):
        r = int(f.nnz_in(i))
        rng_i = spec.get(f.name_in(i), [(-1.0, 1.0)])
        if callable(rng_i):   # ranges by the number of rows (the closed-loop state z)
            rng_i = rng_i(int(f.size1_in(i)))
        if r % len(rng_i):
            raise WMRInputError(f"INPUT_RANGES[{name!r}][{f.name_in(i)!r}]: expected 1 pair or "
                                f"one per row, found {len(rng_i)} for {r} nonzeros")
        rng_i = list(rng_i) * (r // len(rng_i))   # one pair per row, repeated per column
        lo = np.array([a for a, _ in rng_i])
        hi = np.array([b for _, b in rng_i])
        out.append((lo + (hi - lo) * rng.uniform(size=(n, r))).astype(np.float32))
    return out


def _columns(a, shape) -> np.ndarray:
    """(n, rows·cols) samples of dense nonzeros (column-major) -> (rows, n·cols) for ``map``."""
    rows, cols = shape
    n = a.shape[0]
    return a.astype(float).reshape(n, cols, rows).transpose(2, 0, 1).reshape(rows, n * cols)


def float_errors(folder, functions, *, manifest, n_samples: int = 2000, seed: int = 0,
                 det_kappa_margin: dict, out_dir=None, compiler: str = "cc",
                 wmr_object=None) -> dict:
    """Float build against the in-memory double functions, per function and output.

    Parameters
    ----------
    folder : path-like
        The single-precision folder (:func:`write_codegen_single`).
    functions : dict of str to casadi.Function
        The double functions (:func:`~wmr_symbolic.studies.c_export.build_functions`).
    manifest : dict
        The float manifest (sizes of the generated code).
    n_samples : int
        Random input sets per function (half of them with the reference widened towards the
        singular set, for the controller functions).
    seed : int
    det_kappa_margin : dict of str to float
        ``{prefix: margin}`` of the guard settings.
    out_dir : path-like, optional
        Folder of the host program (default: a temporary folder).
    compiler : str
    wmr_object : path-like, optional
        The folder's ``wmr.c`` compiled for the host
        (:func:`~wmr_symbolic.studies.c_target.host_object` with ``compiler``), linked into the
        program in place of compiling it again.

    Returns
    -------
    dict
        ``{function: {output: {"median", "p99", "max", "n"}, "near_singular": {...}}}`` with
        ``|a - b| / max(1, |b|)``; the controller functions split at ``|det κ| =
        SINGULAR_FACTOR × margin`` (``near_singular`` holds the samples below, and their
        ``n``).
    """
    from wmr_symbolic.studies import c_target
    import casadi as ca
    if n_samples < 2:
        raise WMRInputError(f"n_samples: expected >= 2, found {n_samples!r}")
    rng = np.random.default_rng(seed)
    cases, refs, dets = {}, {}, {}
    for name, f in functions.items():
        half = n_samples // 2
        ins = [np.vstack([a, b]) for a, b in zip(_samples(f, name, half, rng, False),
                                                 _samples(f, name, n_samples - half, rng, True))]
        cases[name] = [[a[k] for a in ins] for k in range(n_samples)]
        fm = f.map(n_samples)
        res = fm(*[ca.DM(_columns(a, f.size_in(i))) for i, a in enumerate(ins)])
        res = [res] if f.n_out() == 1 else list(res)
        refs[name] = [np.array(r, dtype=float).T for r in res]
        prefix = next((p for p in sorted(det_kappa_margin, key=len, reverse=True)
                       if name.startswith(p)), None)
        upd = functions.get(f"{prefix}controller_update") if prefix else None
        if upd is not None and name in (f"{prefix}controller_step", f"{prefix}controller_update"):
            uin = ins[:5] + [np.full((n_samples, 1), 0.001, np.float32),
                             np.full((n_samples, 1), 1e3, np.float32)] if name.endswith(
                "step") else ins
            d = upd.map(n_samples)(*[ca.DM(a.astype(float).T) for a in uin])[-1]   # vectors
            dets[name] = np.abs(np.array(d, dtype=float).ravel()) / det_kappa_margin[prefix]
    layout = manifest["functions"]
    with tempfile.TemporaryDirectory(prefix="wmr-float-") as tmp:
        where = Path(out_dir) if out_dir is not None else Path(tmp)
        src = c_target.target_program_source(cases, layout=layout)
        exe = c_target.build_host_program(folder, source=src, out_dir=where, compiler=compiler,
                                          wmr_object=wmr_object)
        from wmr_symbolic.engines import build
        got = c_target.parse_outputs(build.run_compiler([exe], what="running the float "
                                                        "program on the host").stdout)["values"]
    out = {}
    for name, f in functions.items():
        sizes = [int(f.nnz_out(j)) for j in range(f.n_out())]
        vals = np.array([got[(name, k)] for k in range(n_samples)], dtype=float)
        near = dets.get(name, np.full(n_samples, np.inf)) < SINGULAR_FACTOR
        entry, pos = {"n": int((~near).sum()), "near_singular": {"n": int(near.sum())}}, 0
        for j, nnz in enumerate(sizes):
            a, b = vals[:, pos:pos + nnz], refs[name][j].reshape(n_samples, nnz)
            pos += nnz
            err = (np.abs(a - b) / np.maximum(1.0, np.abs(b))).max(axis=1)
            for key, mask in (("away", ~near), ("near", near)):
                e = err[mask]
                stats = ({"median": float(np.median(e)), "p99": float(np.quantile(e, 0.99)),
                          "max": float(e.max())} if e.size else None)
                if key == "away":
                    entry[f.name_out(j)] = stats
                else:
                    entry["near_singular"][f.name_out(j)] = stats
        out[name] = entry
    return out


# ----------------------------------------------------------------------------------------------
# the float controller driving the double plant
# ----------------------------------------------------------------------------------------------

def _loop_with_controller(loop, controller, *, critic_step=None):
    """A copy of ``loop`` whose step is :func:`rk4_generic_step` of ``controller`` (and
    ``critic_step``) for its scenario, uncompiled (an MX graph, evaluated by CasADi's virtual
    machine): the harness of the float closed loop, which the tables run compiled."""
    import copy

    from wmr_symbolic.robot.closedloop import StepFunctions
    from wmr_symbolic.studies.c_float_host import scenario_step
    other = copy.copy(loop)
    other.__dict__.pop("horizon", None)
    other.fns = StepFunctions(rhs=loop.fns.rhs, signals=loop.fns.signals, step=scenario_step(
        loop, rk4_generic_step(loop, controller=controller, critic_step=critic_step)))
    return other


def float_closed_loop(config, *, float_functions, prefix: str, build_cache=None) -> dict:
    """One scenario in double and with the float controller driving the double plant.

    Parameters
    ----------
    config : wmr_symbolic.robot.scenarios.ScenarioConfig
        The scenario (its preset applied); its nominal parameters and controller settings must
        be those of the exported controller of ``prefix`` (the caller checks).
    float_functions : dict of str to casadi.Function
        The float library (:func:`~wmr_symbolic.studies.c_float_steps.float_library`): its
        compiled ``<prefix>float_rk4_step`` (the float ``controller_step`` and, multi-rate,
        the float ``critic_step`` inside the RK4 step) is run.
    prefix : str
    build_cache : optional
        For the double run's compiled step.

    Returns
    -------
    dict
        ``{"double": SimulationResult, "float": SimulationResult, "loop": WMRClosedLoop}``
        (the float run's method is ``"rk4, float controller"``; ``loop`` is the double run's).
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.studies.c_float_host import run_step
    loop = WMRClosedLoop(config, build_cache=build_cache)
    double = loop.simulate()
    single = run_step(loop, float_functions[prefix + "float_rk4_step"],
                      method="rk4, float controller")
    return {"double": double, "float": single, "loop": loop}


def closed_loop_table(folder, *, manifest, configs, scenarios=None, build_cache=None) -> list:
    """The float closed loop against the double one, every scenario and preset.

    Parameters
    ----------
    folder : path-like
        The single-precision folder.
    manifest : dict
        Its manifest.
    configs : dict of str to ScenarioConfig
        ``{prefix: exported configuration}`` (``"wmr_"``: paper, ``"wmr_learned_"``: learned):
        the controller of each scenario must have the same nominal parameters and controller
        settings.
    scenarios : sequence of str or ScenarioConfig, optional
        Built-in scenarios by name, or configurations (default all built-in scenarios).
    build_cache : optional

    Returns
    -------
    list of dict
        One row per (scenario, preset): ``scenario``, ``preset``, ``status`` and ``outcome``
        (double, float), ``cost`` (double, float) and ``cost_rel``, ``final_error`` [m]
        (double, float) and ``final_error_diff``, and ``met`` (the targets of
        :data:`LOOP_TARGETS`).
    """
    # the same library as the sampled loop's (c_float_loop.sampled_table): compiled once
    ctrl = float_library(folder, manifest=manifest, configs=configs, build_cache=build_cache)
    return [closed_loop_row(case, float_functions=ctrl, build_cache=build_cache)[0]
            for case in exported_cases(configs=configs, scenarios=scenarios)]


def closed_loop_row(case, *, float_functions, build_cache=None) -> tuple:
    """One row of :func:`closed_loop_table`, and the simulator's double run it compares with.

    Parameters
    ----------
    case : (str, str, ScenarioConfig, ScenarioConfig)
        ``(label, prefix, exported, cfg)`` of
        :func:`~wmr_symbolic.studies.c_float_host.exported_cases`.
    float_functions : dict of str to casadi.Function
        The float library (:func:`~wmr_symbolic.studies.c_float_steps.float_library`).
    build_cache : optional

    Returns
    -------
    (dict, SimulationResult, WMRClosedLoop)
        The row (:func:`closed_loop_table`), the double run (``WMRClosedLoop(cfg,
        build_cache=build_cache).simulate()``, which the sampled loop's row also reports) and
        its loop (the sampled loop's row runs the same scenario).
    """
    label, prefix, exported, cfg = case
    r = float_closed_loop(cfg, float_functions=float_functions, prefix=prefix,
                          build_cache=build_cache)
    return (precision_row(label=label, preset=exported.preset, double=r["double"].metrics,
                          single=r["float"].metrics), r["double"], r["loop"])


def _case_rows(case, *, library, build_cache) -> tuple:
    """The rows of one (scenario, preset) case in both closed-loop tables (a worker task of
    :func:`_readme`): :func:`closed_loop_row` and
    :func:`~wmr_symbolic.studies.c_float_loop.sampled_row` with the simulator's double run of
    the first and its loop (deterministic: the numbers of a second run).  ``library``:
    :func:`~wmr_symbolic.studies.c_float_steps.library_source` (loaded from the build cache, or
    inherited from the parent's memo)."""
    from wmr_symbolic.studies.c_float_loop import sampled_row
    fl = load_library(library, build_cache=build_cache)
    row, double, loop = closed_loop_row(case, float_functions=fl, build_cache=build_cache)
    return row, sampled_row(case, float_functions=fl, simulator=double.metrics, loop=loop,
                            build_cache=build_cache)


# ----------------------------------------------------------------------------------------------
# the README of the single-precision folder
# ----------------------------------------------------------------------------------------------

#: Input sets per function of the README's error table and its seed.
README_SAMPLES = {"n_samples": 2000, "seed": 0}


def _g(x) -> str:
    return "-" if x is None else f"{x:.2g}"


def _error_rows(errors: dict) -> str:
    rows = []
    for name, e in errors.items():
        near = e["near_singular"]
        outs = [k for k in e if k not in ("n", "near_singular")]
        for o in outs:
            st, ns = e[o], near.get(o)
            rows.append(f"| `{name}` | `{o}` | {_g(st['median'])} | {_g(st['p99'])} | "
                        f"{_g(st['max'])} | {near['n']} | {_g(ns['max'] if ns else None)} |")
    return "\n".join(rows)


def _loop_rows(rows) -> str:
    return "\n".join(
        f"| `{r['scenario']}` | {r['preset']} | {r['status'][0]} / {r['status'][1]} | "
        f"{r['cost'][0]:.7g} | {r['cost'][1]:.7g} | {r['cost_rel']:.1g} | "
        f"{r['final_error'][0]:.2g} | {r['final_error'][1]:.2g} | "
        f"{'yes' if r['met'] else 'no'} |" for r in rows)


def _sampled_rows(rows) -> str:
    return "\n".join(
        f"| `{r['scenario']}` | {r['preset']} | {r['status'][0]} / {r['status'][1]} | "
        f"{r['cost'][0]:.7g} | {r['cost'][1]:.7g} | {r['cost_rel']:.1g} | "
        f"{r['final_error'][0]:.2g} | {r['final_error'][1]:.2g} | "
        f"{'yes' if r['met'] else 'no'} | {r['simulator_status']}, {r['simulator_cost']:.7g} | "
        f"{r['hold_cost_rel']:.1g} | {r['hold_final_error_diff']:.1g} |" for r in rows)


def _target_section(report) -> str:
    from wmr_symbolic.studies.c_target import REPEATS
    if report is None:
        return ("Not measured in this export: `wmr codegen --precision single --cortex-m4f` "
                "cross-compiles the folder with `arm-none-eabi-gcc` and runs it on "
                "`qemu-system-arm` (Debian packages `gcc-arm-none-eabi`, "
                "`libnewlib-arm-none-eabi`, `qemu-system-arm`) and writes the code size, stack "
                "and instructions per call here.")
    b = report["build"]
    rows = "\n".join(f"| `{n}` | {v['text_bytes']} | {v['stack_bytes']} | "
                      f"{report['instructions'][n]:.0f} |" if n in report["instructions"] else
                      f"| `{n}` | {v['text_bytes']} | {v['stack_bytes']} | - |"
                      for n, v in b["functions"].items())
    dref = ", ".join(b["double_references"]) or "none"
    ulp = ", ".join(f"`{n}` {u}" for n, u in report["ulp"].items())
    return (f"`{b['compiler']}`, `{' '.join(b['flags'])}`.  Code size: the `.text` of the "
            f"function and of every function of `wmr.c` it calls; stack: `-fstack-usage` of "
            f"the function and its deepest chain of calls; instructions "
            f"per call: `{report['emulator']}`, machine `{report['machine']}` (a Cortex-M4F), "
            f"`-icount shift=0`, {REPEATS} calls between two SysTick readings (QEMU's count of "
            f"executed instructions, not a cycle model of a real core).\n\n"
            f"| function | .text [bytes] | stack [bytes] | instructions per call |\n"
            f"|---|---|---|---|\n{rows}\n\n"
            f"A controller with Bellman-error extrapolation (`wmr_learned_`) has the Bellman "
            f"error of every extrapolation point and the Cholesky solve unrolled in its code.  "
            f"Its looped form (`wmr_symbolic.studies.c_export.looped_controller_function`: one "
            f"body per point in CasADi's `MapSum` loop, the outer products by a looped matrix "
            f"product, a looped LDL' solve; the same values to rounding) has a tenth of that "
            f"code and a work array `w` of a few hundred entries, but still more than 4 kB of "
            f"code: the law (18) part, CasADi's LDL' solve and the glue around the loop come "
            f"close to that budget before the body of a point is counted; the export keeps the "
            f"unrolled form.\n\n"
            f"Soft-double helpers (`__aeabi_d*`) or double math functions referenced: {dref}.  "
            f"The emulator against the host float build on the same inputs (largest "
            f"difference in units in the last place over the outputs): {ulp}.")


def _readme(folder, manifest, funcs, configs, cfg, *, command, cache, cortex_m4f,
            progress, workers) -> str:
    import contextlib
    import tempfile as _tmp

    from wmr_symbolic.core.parallel import ForkedPool
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies import c_target
    from wmr_symbolic.studies.c_export import DEFAULT_SCENARIO
    from wmr_symbolic.studies.c_folder import fill_template
    from wmr_symbolic.studies.c_target import ARM_FLAGS, TARGET_FLAGS
    margins = {p: guard_settings(c).det_kappa_margin for p, (_, c) in configs.items()}
    names = [n for n in funcs if n.endswith(("controller_step", "controller_update"))
             or n in ("wmr_policy", "wmr_critic_value", "wmr_observer")]
    default = BUILTIN[DEFAULT_SCENARIO]
    scenarios = (None if (cfg.params, cfg.controller) == (default.params, default.controller)
                 else [cfg])
    exported = {p: c for p, (_, c) in configs.items()}
    cases = exported_cases(configs=exported, scenarios=scenarios)
    target_samples = None
    if cortex_m4f:
        rng = np.random.default_rng(README_SAMPLES["seed"])
        run = [n for n in funcs if n.endswith(("controller_step", "controller_update"))]
        target_samples = {}
        for n in run:
            ins = _samples(funcs[n], n, c_target.TARGET_SAMPLES, rng, False)
            target_samples[n] = [[a[k] for a in ins] for k in range(c_target.TARGET_SAMPLES)]
    # the library of both closed-loop tables, before the workers fork: compiled once (a
    # worker loads it from the build cache or, without a cache folder, inherits it)
    library = library_source(folder, manifest=manifest, configs=exported, build_cache=cache)
    load_library(library, build_cache=cache)
    calls = [(_case_rows, (case,), {"library": library, "build_cache": cache},
              f"{case[0]} {case[2].preset}") for case in cases]
    report(progress, 0, "closed loops in float (every scenario and preset, simulated and "
                        "sampled as on the chip" + (f", in {min(workers, len(calls))} processes"
                                                    if workers > 1 else "") + "), float "
                        "against double on the host" + (", Cortex-M4F: cross-compiling and "
                                                        "running on QEMU" if cortex_m4f else "")
                        + " ...")
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(_tmp.TemporaryDirectory(prefix="wmr-float-")))
        pool = (stack.enter_context(ForkedPool(workers=min(workers, len(calls))))
                if workers > 1 else None)
        futures = [pool.submit(fn, *a, **kw) for fn, a, kw, _ in calls] if pool else None
        # meanwhile, in this process: the compilers and the programs (wmr.c compiled once for
        # every host program)
        host = c_target.host_object(folder, out_dir=tmp)
        (tmp / "errors").mkdir()
        errors = float_errors(folder, {n: funcs[n] for n in names}, manifest=manifest,
                              det_kappa_margin=margins, out_dir=tmp / "errors",
                              wmr_object=host, **README_SAMPLES)
        target = None
        if cortex_m4f:
            (tmp / "m4f").mkdir()
            target = c_target.target_report(folder, manifest=manifest, functions=run,
                                            samples=target_samples, out_dir=tmp / "m4f",
                                            host_wmr_object=host)
        done = ([f.result() for f in futures] if pool else
                [fn(*a, **kw) for fn, a, kw, _ in calls])
    rows = [r for r, _ in done]
    sampled = [r for _, r in done]
    floor = next(iter(manifest["single_precision"]["floors"].values()), "-")
    return fill_template(
        "README_float.md.in", header=artifacts.commented_header(command,
                                                                manifest["inputs_sha256"], "md"),
        floor=f"`{floor}`", command=command, arm_flags=" ".join(ARM_FLAGS),
        target_flags=" ".join(TARGET_FLAGS), rate_hz=f"{1 / cfg.dt:g}",
        target_section=_target_section(target), n_samples=README_SAMPLES["n_samples"],
        seed=README_SAMPLES["seed"], singular_factor=f"{SINGULAR_FACTOR:g}",
        error_rows=_error_rows(errors), cost_rtol=f"{LOOP_TARGETS['cost_rtol']:g}",
        error_atol_mm=f"{LOOP_TARGETS['final_error_atol'] * 1e3:g}", loop_rows=_loop_rows(rows),
        dt_ms=f"{cfg.dt * 1e3:g}", sampled_rows=_sampled_rows(sampled))
