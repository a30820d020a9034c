"""``wmr compare`` over several scenarios: the tasks, the worker processes and their progress.

:func:`run_compare` compares the built-in scenarios (:func:`check_scenarios`) and a user's
configurations (:func:`compare_entries`: each runs exactly its configured controller) with
:func:`~wmr_symbolic.studies.compare_scenario.compare_scenario` and returns a
:class:`~wmr_symbolic.studies.compare_result.CompareResult`; the value-function slices and
the horizon study are tasks of their own, which run in forked worker processes with
``workers > 1`` (:class:`~wmr_symbolic.core.parallel.ForkedPool`, each task reporting its
progress through the reporter it is given).  :func:`progress_steps` is the number of
progress steps it reports.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import ConfigError, WMRTypeError
from wmr_symbolic.core.progress import Prefixed, check_progress
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.scenarios import (
    BUILTIN,
    PRESETS,
    ScenarioConfig,
    load_config,
    preset_name,
)
from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design, problem_key
from wmr_symbolic.studies.compare import rhc_controller
from wmr_symbolic.studies.compare_result import CompareResult
from wmr_symbolic.studies.compare_scenario import (
    COMPARE_KEYS,
    compare_scenario,
    default_controllers,
    disturbed,
    initial_poses,
    with_parts,
)
from wmr_symbolic.studies.compare_settings import CompareSettings
from wmr_symbolic.studies.compare_slices import slice_arrays, slice_costs
from wmr_symbolic.studies.compare_study import horizon_study

__all__ = ["DEFAULT_SCENARIOS", "CompareEntry", "check_scenarios", "compare_entries",
           "progress_steps", "TaskOutput", "TaskResult", "run_compare"]

#: Scenarios compared by default: every built-in one.  For the disturbed ones the closed loops
#: run with slip and τ_d (same observer for every controller) while J* is the optimum of the
#: nominal benchmark problem, so their ratios are not bounded below by 1.
DEFAULT_SCENARIOS = tuple(BUILTIN)


def check_scenarios(*, scenarios, name: str = "scenarios") -> tuple[str, ...]:
    """Check scenario names against :data:`wmr_symbolic.robot.scenarios.BUILTIN`.

    Parameters
    ----------
    scenarios : sequence of str
        Names to check (at least one).
    name : str
        Name of the quantity in the error message (e.g. ``"--scenarios"`` for the CLI).

    Returns
    -------
    tuple of str
        The names, in the given order.

    Raises
    ------
    ConfigError
        If a name is unknown or none is given.
    """
    names = tuple(scenarios)
    bad = [n for n in names if n not in BUILTIN]
    if bad or not names:
        hint = (" (a scenario file is given with --config FILE)"
                if any(str(b).endswith(".toml") for b in bad) else "")
        raise ConfigError(f"{name}: expected names among {', '.join(BUILTIN)}, found "
                          f"{', '.join(map(repr, bad)) or 'none'}{hint}")
    return names


@dataclass(frozen=True, kw_only=True, eq=False)
class CompareEntry:
    """One section of the comparison: a scenario and the ADP controllers scored on it.

    Attributes
    ----------
    name : str
        The section (the scenario's name; unique in a comparison).
    cfg : ScenarioConfig
        The scenario: its ``J*``, LQR and NMPC.
    controllers : dict of str to ScenarioConfig
        The ADP controllers by preset: every preset for a built-in scenario, the configured one
        for a user's configuration.
    source : str
        ``"built-in"``, or the configuration files (or ``"python"`` for a ScenarioConfig
        object), comma-separated.
    sources : dict of str to str
        Where each controller comes from, by preset.
    """

    name: str
    cfg: ScenarioConfig
    controllers: dict
    source: str
    sources: dict


def compare_entries(*, scenarios=(), configs=()) -> tuple:
    """The sections of a comparison: built-in scenarios and a user's configurations.

    Parameters
    ----------
    scenarios : sequence of str
        Built-in scenario names (:func:`check_scenarios`); each is compared with every preset.
    configs : sequence of ScenarioConfig or path
        A user's scenarios: TOML files (:func:`~wmr_symbolic.robot.scenarios.load_config`) or
        ``ScenarioConfig`` objects; each is compared with exactly its configured controller (its
        preset's keys in the report).

    Returns
    -------
    tuple of CompareEntry
        Built-in scenarios first, then the configurations, in the given order.

    Raises
    ------
    ConfigError
        An unknown scenario, a bad file, no section at all, or two sections of the same name.
    """
    names = check_scenarios(scenarios=scenarios) if tuple(scenarios) else ()
    out = [CompareEntry(name=n, cfg=BUILTIN[n], controllers=default_controllers(BUILTIN[n]),
                        source="built-in", sources={p: "built-in" for p in PRESETS})
           for n in names]
    for i, c in enumerate(configs):
        if isinstance(c, ScenarioConfig):
            cfg, source = c, "python"
        elif isinstance(c, (str, os.PathLike)):
            cfg, source = load_config(config=c), str(c)
        else:
            raise WMRTypeError(f"configs[{i}]: expected a ScenarioConfig or a TOML path, found "
                               f"{type(c).__name__}")
        # the presets of one scenario (``heavy`` and ``heavy_learned``) share a section, as the
        # presets of a built-in scenario do, when everything but the critic's law agrees
        base = preset_name(cfg.name, "paper")
        host = next((j for j, e in enumerate(out) if e.source != "built-in"
                     and e.name == base and cfg.preset not in e.controllers
                     and _same_scenario(e.cfg, cfg)), None)
        if host is None:
            out.append(CompareEntry(name=base, cfg=replace(cfg, name=base),
                                    controllers={cfg.preset: cfg}, source=source,
                                    sources={cfg.preset: source}))
        else:
            e = out[host]
            ctrls = {**e.controllers, cfg.preset: cfg}
            ctrls = {p: ctrls[p] for p in PRESETS if p in ctrls}   # in the order of PRESETS
            first = next(iter(ctrls.values()))
            out[host] = CompareEntry(name=e.name, cfg=replace(first, name=e.name),
                                     controllers=ctrls, source=f"{e.source}, {source}",
                                     sources={**e.sources, cfg.preset: source})
    if not out:
        raise ConfigError("scenarios: expected at least one built-in scenario or configuration, "
                          "found none")
    seen: dict = {}
    for e in out:
        if e.name in seen:
            raise ConfigError(f"scenario name {e.name!r}: expected one section per name, found "
                              f"it in {seen[e.name]} and in {e.source} (set 'name' in the file)")
        seen[e.name] = e.source
    return tuple(out)


#: The controller settings that belong to the critic's law: two configurations that differ in
#: these only are two controllers of one scenario.
CRITIC_LAW_KEYS = ("alpha1", "alpha2", "stabilizing_switch", "probe_amplitude",
                   "probe_frequencies", "probe_t_end", "weight_bound", "learning",
                   "extrapolation")


def _same_scenario(a: ScenarioConfig, b: ScenarioConfig) -> bool:
    """Whether ``a`` and ``b`` differ at most in the critic's law, its initial weights, the
    preset and the name (then the LQR, the NMPC and J* of one serve both)."""
    law = {k: getattr(b.controller, k) for k in CRITIC_LAW_KEYS}

    def plain(c):
        return replace(c, name="x", preset="paper", W0=b.W0,
                       controller=replace(c.controller, **law))
    return plain(a) == plain(b)


def _steps_of(settings: CompareSettings, n_poses: int, with_rhc: bool, is_disturbed: bool,
              name: str) -> int:
    n = (3 if with_rhc else 2) * n_poses + 1
    if with_rhc and settings.grid.study_scenario == name:
        n += 1
    if settings.grid.slice_points and not is_disturbed:
        n += 2
    return n


def progress_steps(*, scenarios=(), configs=(), settings: CompareSettings | None = None,
                   with_rhc: bool = True) -> int:
    """Number of progress steps :func:`run_compare` reports (the total of a progress bar).

    Parameters
    ----------
    scenarios, configs : sequence
        As :func:`compare_entries` takes them (or ``configs`` a tuple of CompareEntry).
    settings : CompareSettings, optional
    with_rhc : bool
        As given to :func:`run_compare`.

    Returns
    -------
    int
        Per scenario: two per initial pose and a third for its RHC (if run), one for the HJB
        statistics, on the nominal plant with slices two for the value-function slices, and
        one for the horizon study (its scenario, with the RHC).
    """
    settings = settings or CompareSettings()
    total = 0
    for e in _entries(scenarios, configs):
        total += _steps_of(settings, len(initial_poses(e.cfg, settings)), with_rhc,
                           disturbed(e.cfg), e.name)
    return total


def _entries(scenarios, configs) -> tuple:
    configs = tuple(configs)
    if configs and all(isinstance(c, CompareEntry) for c in configs) and not tuple(scenarios):
        return configs
    return compare_entries(scenarios=scenarios, configs=configs)


@dataclass(frozen=True)
class TaskOutput:
    """One output of a task of :func:`run_compare`.

    Attributes
    ----------
    kind : str
        ``"scenario"`` (a :class:`~wmr_symbolic.studies.compare_scenario.ScenarioComparison`
        without slices and study), ``"slices"`` (a
        :class:`~wmr_symbolic.studies.compare_slices.SliceCosts`) or ``"study"`` (a
        :class:`~wmr_symbolic.studies.compare_study.HorizonStudy`).
    name : str
        The scenario.
    value : object
    """

    kind: str
    name: str
    value: object


@dataclass(frozen=True)
class TaskResult:
    """What a task of :func:`run_compare` returns.

    Attributes
    ----------
    outputs : tuple of TaskOutput
    hits, misses : int
        Results the task took from the cache and results it computed and stored there.
    """

    outputs: tuple = ()
    hits: int = 0
    misses: int = 0


def _run_group(names, settings, with_rhc, progress=None, store=None, entries=None) -> TaskResult:
    """One task of :func:`run_compare`: compare the given scenarios of one benchmark problem
    (they share its J* solutions in memory) without their slices, or run the horizon study
    (``names = ("study", name)``), or compute the J* of a scenario's value-function slices
    (``names = ("slices", name)``), or compile the RTI linearisation into ``store``
    (``names = ("prepare_rti", name)``).  ``progress`` is the reporter of this task (in a
    worker process, the pool's); ``entries`` maps the names to their :class:`CompareEntry`."""
    hits0, misses0 = (store.hits, store.misses) if store is not None else (0, 0)

    def result(outputs=()):
        if store is None:
            return TaskResult(outputs=tuple(outputs))
        return TaskResult(outputs=tuple(outputs), hits=store.hits - hits0,
                          misses=store.misses - misses0)

    if names[0] == "prepare_rti":  # compile the RTI linearisation into the store, no output
        cfg = entries[names[1]].cfg
        rhc_controller(cfg=cfg, bm=benchmark_model(cfg, eps=settings.problem.eps),
                       design=lqr_design(cfg), settings=settings, compile=True, store=store)
        return result()
    if names[0] in ("study", "slices"):
        cfg = entries[names[1]].cfg
        bm, design = benchmark_model(cfg, eps=settings.problem.eps), lqr_design(cfg)
        tick = Prefixed(progress, names[1])
        if names[0] == "study":
            out = horizon_study(cfg=cfg, bm=bm, design=design, settings=settings, store=store)
            tick.update(1, "horizon study")
        else:
            out = slice_costs(cfg=cfg, settings=settings, bm=bm, design=design, store=store,
                              progress=tick)
        return result([TaskOutput(names[0], names[1], out)])
    outs, cache = [], {}
    for name in names:
        e = entries[name]
        comp = compare_scenario(cfg=e.cfg, controllers=e.controllers, source=e.source,
                                sources=e.sources,
                                settings=settings, progress=progress,
                                with_rhc=with_rhc, problem_cache=cache, with_study=False,
                                store=store, with_slices=False)
        outs.append(TaskOutput("scenario", name, comp))
    return result(outs)


def _run_parallel(groups, other_tasks, settings, with_rhc, progress, cache,
                  workers, entries) -> list[TaskResult]:
    """The parallel path of :func:`run_compare`: forked workers (they inherit the derived
    model).  The first scenario of each benchmark problem runs as a task of its own; the others
    of that problem (a disturbed twin) are submitted when it has finished, so that they reuse
    its ``J*`` solutions and its compiled RTI linearisation from the cache, instead of waiting
    in one long task.  Without a ``cache`` a temporary one serves this run only (and its
    counts are not returned)."""
    import tempfile

    from wmr_symbolic.core.cache import ResultCache
    from wmr_symbolic.core.parallel import ForkedPool
    heads = [names[0] for names in groups.values()]
    followers = {names[0]: names[1:] for names in groups.values()}
    n_tasks = sum(len(names) for names in groups.values()) + len(other_tasks)
    with tempfile.TemporaryDirectory(prefix="wmr_compare_") as tmp:
        store = cache if cache is not None else ResultCache(tmp)
        with ForkedPool(workers=min(workers, n_tasks), progress=progress) as pool:
            reporter = pool.reporter

            def submit(group):
                return pool.submit(_run_group, group, settings, with_rhc, reporter, store,
                                   entries)
            # the longest tasks first: the problems' first scenarios, the slices, the study;
            # before them the RTI linearisation, which every problem shares (one library for
            # the line, circle and switch models): it compiles on one worker while the first
            # problem compiles its shooting interval on the other, instead of after it
            futures = {}
            if with_rhc and settings.rhc.mode == "rti":
                futures[submit(["prepare_rti", heads[0]])] = None
            futures.update({submit([h]): h for h in heads})
            futures.update({submit(task): None for task in other_tasks})
            finished, pending = [], set(futures)
            while pending:
                pool.forward(timeout=0.2)
                for f in [f for f in pending if f.done()]:
                    pending.discard(f)
                    finished.append(f)
                    head = futures[f]
                    if head is not None and f.exception() is None:
                        for name in followers[head]:
                            g = submit([name])
                            futures[g] = None
                            pending.add(g)
        results = [f.result() for f in finished]  # re-raises a worker's failure
    if cache is None:
        results = [TaskResult(outputs=r.outputs) for r in results]
    return results


def run_compare(*, scenarios=None, configs=(), settings: CompareSettings | None = None,
                progress=None, with_rhc: bool = True, workers: int = 1,
                cache=None, build_cache=None) -> CompareResult:
    """Run :func:`~wmr_symbolic.studies.compare_scenario.compare_scenario` for several
    scenarios: built-in ones and a user's configurations.

    Parameters
    ----------
    scenarios : sequence of str, optional
        Names in :data:`wmr_symbolic.robot.scenarios.BUILTIN`, each compared with every preset.
        Default: :data:`DEFAULT_SCENARIOS` without ``configs``, none with them.
    configs : sequence of ScenarioConfig or path
        A user's scenarios (:func:`compare_entries`), each compared with exactly its configured
        controller.
    settings : CompareSettings, optional
    progress : wmr_symbolic.core.progress.Reporter, optional
        :func:`progress_steps` steps, each note prefixed with its scenario's name.
    with_rhc : bool
        Run the receding-horizon NMPC closed loop of each scenario from every initial pose
        scored; without it ``J_NMPC`` is null.
    workers : int
        Worker processes.  With one worker, scenarios that share a benchmark problem
        (:func:`~wmr_symbolic.studies.benchmark_problem.problem_key`, e.g. a nominal scenario
        and its disturbed twin) run as one task and share its ``J*`` solutions in memory; the
        value-function slices of each nominal scenario and the horizon study are tasks of their
        own.  With ``workers > 1`` the tasks run in parallel in forked processes (POSIX) that
        inherit the derived model, and each scenario is a task of its own: the others of a
        problem start when its first has finished and take its ``J*`` solutions from the
        ``cache`` (a temporary one if none is given).  The result is the same as with one
        worker, number for number.
    cache : wmr_symbolic.core.cache.ResultCache, optional
        Reuse the derived model, the ``J*`` solutions (own state, ``2T``, ``h/2``, slices), the
        NMPC closed loops (:func:`~wmr_symbolic.studies.compare_study.cached_rhc_run`), the
        horizon study and the compiled closed loops that an earlier run with exactly the same
        inputs and code stored there, and store the new ones.  None of them depends on the
        critic, so after a change of a critic gain only the closed loops run again
        (after an observer gain, also the NMPC loops and the study; ``J*`` does not depend on
        any controller).  The result is the same with or without it, number for number;
        ``result.cache_counts`` gives ``(reused, computed)`` (with ``workers > 1``, the
        solutions a disturbed twin takes from its nominal scenario in the same run count as
        reused).
    build_cache : wmr_symbolic.core.cache.BuildCache, optional
        Without a ``cache``: where the compiled libraries and the derived model are kept and
        found again (``wmr compare --no-cache`` passes the one of ``$WMR_BUILD_CACHE``); the
        results themselves are then kept in a temporary folder for this run only, and
        ``result.cache_counts`` is ``(0, 0)``.  With a ``cache``, its own build cache is used.

    Returns
    -------
    CompareResult
        ``report = {"settings": settings.to_json(), "scenarios": {name: report}, "keys":
        COMPARE_KEYS}`` and ``arrays = {name: arrays}`` for the plots.
    """
    from wmr_symbolic.core.cache import ResultCache, as_build_cache, check_cache
    check_cache(cache, "cache")
    check_progress(progress)
    if cache is None and build_cache is not None:  # results for this run only, builds shared
        import tempfile
        build = as_build_cache(build_cache)
        with tempfile.TemporaryDirectory(prefix="wmr_compare_") as tmp:
            result = run_compare(scenarios=scenarios, configs=configs, settings=settings,
                                 progress=progress,
                                 with_rhc=with_rhc, workers=workers,
                                 cache=ResultCache(tmp, build=build))
        return CompareResult(report=result.report, arrays=result.arrays)
    settings = settings or CompareSettings()
    if scenarios is None:
        scenarios = () if tuple(configs) else DEFAULT_SCENARIOS
    entries = {e.name: e for e in _entries(scenarios, configs)}
    names = tuple(entries)
    workers = int(check_real(workers, "workers", positive=True, integer=True))
    groups: dict = {}
    for name in names:
        groups.setdefault(problem_key(entries[name].cfg), []).append(name)
    # the longest tasks first (closed loops and RHC of a problem, then the slices, the study)
    extra = []
    if settings.grid.slice_points:
        extra += [["slices", n] for n in names if not disturbed(entries[n].cfg)]
    if with_rhc and settings.grid.study_scenario in names:
        extra.append(["study", settings.grid.study_scenario])
    tasks = list(groups.values()) + extra
    build_model(cache=cache)  # the derived model is loaded from the cache if it is there
    if workers == 1 or len(tasks) == 1:
        results = [_run_group(group, settings, with_rhc, progress, cache, entries)
                   for group in tasks]
    else:
        results = _run_parallel(groups, extra, settings, with_rhc, progress, cache, workers,
                                entries)
    done: dict = {}
    studies: dict = {}
    slices: dict = {}
    for r in results:
        for out in r.outputs:
            {"scenario": done, "study": studies, "slices": slices}[out.kind][out.name] = out.value
    for name, costs in slices.items():  # as compare_scenario would have done
        comp, cfg = done[name], entries[name].cfg
        arrays = slice_arrays(cfg=cfg, design=lqr_design(cfg), costs=costs,
                              weights={p: comp.weights[p] for p in entries[name].controllers},
                              controllers=entries[name].controllers)
        done[name] = with_parts(comp, slices=arrays, notes=costs.notes)
    for name, study in studies.items():
        done[name] = with_parts(done[name], horizon_study=study)
    rep = {"settings": settings.to_json(), "scenarios": {n: done[n].to_json() for n in names},
           "keys": COMPARE_KEYS}
    return CompareResult(report=rep, arrays={n: done[n].arrays() for n in names},
                         cache_counts=(sum(r.hits for r in results),
                                       sum(r.misses for r in results)))
