"""Where does the controller work, and which one wins?  Region-of-attraction maps, a paired
Monte Carlo study and an ablation.

:func:`write_roa_reports` (what ``wmr roa`` does) runs four sweeps of
:func:`~wmr_symbolic.studies.robustness.run_closed_loop_batch` with the resumable Dask engine
(:func:`~wmr_symbolic.engines.sweep.run_sweep`, one LocalCluster shared by all) and writes
their reports (:mod:`wmr_symbolic.studies.roa_report`):

Region of attraction (``roa_runs/``, ``roa.md``, ``roa_maps.png``)
    A grid over the initial heading error θ0 − θ_T(0) in (−π, π] and the lateral offset of the
    tracked point from the reference (± ``lateral_max``), at a fixed longitudinal offset, for
    every controller of :data:`~wmr_symbolic.studies.sweep_controllers.CONTROLLERS` (the list is
    data: a new entry there is a new map here).  Every run is classified by its status (ok,
    not_converged, singular_kappa, torque_bound, non_finite_state, and the NMPC's
    solver_failed).

Paired Monte Carlo (``montecarlo_runs/``, ``montecarlo.md``, ``paired.md``)
    ``mc_samples`` distinct points of a scrambled Sobol design (``scipy.stats.qmc``, seeded)
    over the slip amplitude and frequency, the τ_d amplitude and frequency, the mass and
    inertia errors of the plant and the observer gain (:data:`MC_INPUTS`, each range with its
    reason), on a disturbed scenario from its own initial pose, every sample run with every
    controller (the same draws crossed with the controllers: paired runs).  ``montecarlo.md``
    gives per controller the success rates with Wilson intervals, the worst cases with their
    inputs and run ids (:func:`~wmr_symbolic.studies.robustness.rerun` reruns one) and the rank
    sensitivity of each metric to each input; ``paired.md`` the per-controller table and the
    paired differences with their intervals (:mod:`wmr_symbolic.studies.paired`).

Ablation (``ablation_scenario_runs/``, ``ablation_runs/``, in ``paired.md``)
    Every controller with the variants of :data:`ABLATION_VARIANTS` (observer on / off,
    compensation of d_nominal on / off) on the disturbed scenarios :data:`ABLATION_SCENARIOS`
    from their own pose and on the first ``ablation_samples`` points of the Monte Carlo design.

The sweeps use the same compiled loops (the scenarios differ only in run inputs; the
compensation of d_nominal is a run input too), so a worker compiles once per controller.

The NMPC (controller ``nmpc``) runs in every sweep as the compiled receding-horizon loop of
:mod:`wmr_symbolic.studies.sweep_nmpc` (the plant draw, the disturbance and the observer gain
are inputs of it; its row has the keys of the batched loops' rows), with d_nominal compensated
(its prediction model is system (9)) unless the ablation sets the compensation.

User configurations (``wmr roa --config FILE``, ``ROASettings(configs=...)``)
    The maps and the Monte Carlo study then run on each configuration's robot and reference
    with its controller exactly as configured (controller ``configured``: every gain, the
    extrapolation, the observer; :mod:`wmr_symbolic.studies.robustness`): one map per
    configuration, named by its ``name``, plus the LQR map of each distinct robot/reference
    (:func:`roa_maps`), and the Monte Carlo design over each configuration.  ``roa.json``
    records every map's configuration and effective settings.
"""

from __future__ import annotations

import logging
import math
import sys
from dataclasses import dataclass, field
from numbers import Integral
from pathlib import Path

from wmr_symbolic.core.artifacts import probe_writable
from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import ConfigError, WMRTypeError
from wmr_symbolic.core.process import logger_level
from wmr_symbolic.engines.sweep import (
    check_scheduler,
    run_sweep,
    scheduler_client,
    shared_scheduler,
)
from wmr_symbolic.engines.sweep_spec import SweepSpec
from wmr_symbolic.studies.roa_report import map_config, roa_maps  # noqa: F401 - API
from wmr_symbolic.studies.robustness import (
    CONTROLLERS,
    OUTPUT_KEYS,
    SWEEP_KEYS,
    UserScenario,
    controller_name,
    loop_key,
    scenario_config,
    sweep_run_function,
)

__all__ = ["ROASettings", "MC_INPUTS", "ABLATION_SCENARIOS", "ABLATION_VARIANTS", "RUN_FOLDERS",
           "ablation_specs", "roa_spec", "montecarlo_spec", "heading_grid",
           "lateral_grid", "write_roa_reports", "rerun_report", "roa_maps", "map_config",
           "loop_representatives"]

#: Monte Carlo inputs: sweep key -> (low, high, meaning of the range, reason for the range).
MC_INPUTS: dict = {
    "slip_scale": (0.0, 10.0, "x the scenario's slip amplitudes (0.03, 0.02; 0.02 m/s)",
                   "from no slip to ten times the paper's scenario, so that the design holds "
                   "slip the paper's own scenario does not test"),
    "slip_frequency": (0.1, 3.0, "slip angular frequency [rad/s]",
                       "brackets the scenario's 0.5 rad/s, from a quasi-static drift to a "
                       "slip changing faster than the robot settles"),
    "tau_d_scale": (0.0, 5.0, "x the scenario's tau_d amplitudes (1.0, 0.8 N m)",
                    "from none to five times the paper's scenario (5 N m, 5 % of the 100 N m "
                    "actuator bound)"),
    "tau_d_frequency": (0.2, 5.0, "tau_d angular frequency [rad/s]",
                        "brackets the scenario's 1 rad/s and reaches above the bandwidth of "
                        "the lowest observer gains (2 1/s), where the estimate must lag"),
    "mass_scale": (0.7, 1.3, "plant m_G, m_w = nominal x factor (model error)",
                   "a ±30 % mass error: a payload, or a model that was never weighed"),
    "inertia_scale": (0.7, 1.3, "plant I_G, I_w, I_D = nominal x factor (model error)",
                      "a ±30 % inertia error, independent of the mass error"),
    "observer_gain": (2.0, 40.0, "observer gain k [1/s]",
                      "a tenth to twice the paper's 20 1/s: how much the robustness depends on "
                      "this one tuning choice"),
}

#: The run tables of ``wmr roa``: maps, paired Monte Carlo, ablation on the scenarios and on the
#: design.
RUN_FOLDERS = ("roa_runs", "montecarlo_runs", "ablation_scenario_runs", "ablation_runs")

#: The disturbed built-in scenarios of the ablation (each from its own pose, over its own
#: horizon: at 10 s the switch scenario would not have switched yet).
ABLATION_SCENARIOS = ("line_disturbed", "circle_disturbed", "switch_disturbed")

#: Runs per task of the ablation on the scenarios: its runs are few and long (each scenario's
#: own horizon) and need many loops, so small tasks spread them over the workers (one task of
#: ``batch_size`` runs would run them all on one worker).
ABLATION_SCENARIO_BATCH = 4

#: The ablation's variants: name -> (observer, compensate_nominal).  ``full`` is the paper's
#: compensation (21) of the observer's estimate d̂; ``no_observer`` drops d̂
#: (:data:`~wmr_symbolic.studies.robustness.OBSERVER_OFF_GAIN`), ``nominal`` adds the
#: compensation of d_nominal, ``nominal_only`` compensates d_nominal alone.
ABLATION_VARIANTS: dict = {
    "full": (True, False),
    "no_observer": (False, False),
    "nominal": (True, True),
    "nominal_only": (False, True),
}

def _int(value, name, low):
    if isinstance(value, bool) or not isinstance(value, Integral) or value < low:
        raise ConfigError(f"{name}: expected an integer >= {low}, found {value!r}")
    return int(value)


@dataclass(frozen=True, kw_only=True)
class ROASettings:
    """What ``wmr roa`` computes (defaults: >= 25 x 25 map points and 256 paired Monte Carlo
    samples per controller, 32 ablation samples per controller and variant).

    Parameters
    ----------
    scenario : str
        Built-in scenario of the maps (default ``circle_nominal``: no disturbance).
    controllers : tuple of str
        Names in :data:`~wmr_symbolic.studies.sweep_controllers.CONTROLLERS` (default: all of them).
    n_heading, n_lateral : int
        Grid points (>= 2) over the heading error in (−π, π] and the lateral offset (default
        26 x 25: an even heading count puts 0 on the grid).
    lateral_max : float
        Half range of the lateral offset [m] (> 0).
    longitudinal : float
        Longitudinal offset of the tracked point for the whole map [m].
    t_final : float
        Horizon of the map runs [s] (default 10 s: no map run ends ``not_converged``, and the
        ok areas of the paper's ADP and LQR, 9.36 and 9.57 rad·m, match those of a 32 x 25
        grid at 15 s, 9.35 and 9.49 rad·m).
    mc_scenario : str
        Built-in scenario of the Monte Carlo runs (default ``circle_disturbed``).
    mc_samples : int
        Monte Carlo samples (>= 1; a power of 2 keeps the Sobol design balanced), each run with
        every controller of ``controllers`` (paired runs).
    mc_t_final : float
        Horizon of the Monte Carlo runs [s].
    ablation_samples : int
        Samples of the ablation on the Monte Carlo design (>= 1; the first points of the
        same Sobol sequence), each run with every controller and every variant of
        :data:`ABLATION_VARIANTS`.
    ablation_scenarios : tuple of str
        Built-in scenarios the ablation also runs every controller and variant on, from
        their own pose over their own horizon (default :data:`ABLATION_SCENARIOS`; each
        reference other than the maps' costs one more compiled loop per controller and
        compensation).
    seed : int
        Seed of the Sobol design and of the bootstrap intervals.
    batch_size : int
        Runs per Dask task (one compiled batched call per controller and task).
    configs : tuple of UserScenario
        User configurations (default none): when given, the maps and the Monte Carlo study
        run on them instead of ``scenario``, ``mc_scenario`` and ``controllers``
        (:func:`roa_maps`).
    """

    scenario: str = "circle_nominal"
    controllers: tuple = field(default_factory=lambda: tuple(CONTROLLERS))
    n_heading: int = 26
    n_lateral: int = 25
    lateral_max: float = 1.0
    longitudinal: float = 0.0
    t_final: float = 10.0
    mc_scenario: str = "circle_disturbed"
    mc_samples: int = 256
    mc_t_final: float = 10.0
    ablation_samples: int = 32
    ablation_scenarios: tuple = ABLATION_SCENARIOS
    seed: int = 12
    batch_size: int = 64
    configs: tuple = ()

    def __post_init__(self):
        from wmr_symbolic.robot.scenarios import BUILTIN
        for name in ("scenario", "mc_scenario"):
            if getattr(self, name) not in BUILTIN:
                raise ConfigError(f"{name}: expected one of {', '.join(BUILTIN)}, found "
                                  f"{getattr(self, name)!r}")
        ab = self.ablation_scenarios
        if isinstance(ab, str) or not isinstance(ab, (tuple, list)) or not ab:
            raise WMRTypeError(f"ablation_scenarios: expected a non-empty tuple of names, found "
                               f"{ab!r}")
        if any(a not in BUILTIN for a in ab) or len(set(ab)) != len(ab):
            raise ConfigError(f"ablation_scenarios: expected distinct names of "
                              f"{', '.join(BUILTIN)}, found {list(ab)!r}")
        object.__setattr__(self, "ablation_scenarios", tuple(ab))
        ctrl = self.controllers
        if isinstance(ctrl, str) or not isinstance(ctrl, (tuple, list)) or not ctrl:
            raise WMRTypeError(f"controllers: expected a non-empty tuple of names, found {ctrl!r}")
        bad = [c for c in ctrl if c not in CONTROLLERS]
        if bad or len(set(ctrl)) != len(ctrl):
            raise ConfigError(f"controllers: expected distinct names of {', '.join(CONTROLLERS)}, "
                              f"found {list(ctrl)!r}")
        object.__setattr__(self, "controllers", tuple(ctrl))
        for name, low in (("n_heading", 2), ("n_lateral", 2), ("mc_samples", 1),
                          ("ablation_samples", 1), ("seed", 0),
                          ("batch_size", 1)):
            object.__setattr__(self, name, _int(getattr(self, name), name, low))
        for name in ("lateral_max", "t_final", "mc_t_final"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, positive=True))
        object.__setattr__(self, "longitudinal", check_real(self.longitudinal, "longitudinal"))
        cf = self.configs
        if not isinstance(cf, (tuple, list)) or not all(isinstance(c, UserScenario) for c in cf):
            raise WMRTypeError(f"configs: expected a tuple of UserScenario, found {cf!r}")
        if len({c.name for c in cf}) != len(cf):
            raise ConfigError(f"configs: expected distinct names, found {[c.name for c in cf]}")
        object.__setattr__(self, "configs", tuple(cf))

    def as_dict(self) -> dict:
        """The settings as JSON values (the configurations by name, file and hash)."""
        d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()
             if not k.startswith("_") and k != "configs"}
        if self.configs:
            d["configs"] = [{k: v for k, v in c.record().items() if k != "settings"}
                            for c in self.configs]
        return d


def heading_grid(n: int) -> list[float]:
    """``n`` headings evenly spaced over (−π, π]: −π + 2π(i + 1)/n [rad] (0 is one for even n)."""
    return [float(-math.pi + 2 * math.pi * (i + 1) / n) for i in range(n)]


def lateral_grid(n: int, half: float) -> list[float]:
    """``n`` lateral offsets evenly spaced over [−half, half] [m]."""
    return [float(-half + 2 * half * i / (n - 1)) for i in range(n)]


def roa_spec(settings: ROASettings) -> SweepSpec:
    """The region-of-attraction sweep: controller x heading error x lateral offset."""
    s = settings
    grid = {"heading_error0": heading_grid(s.n_heading),
            "lateral_offset0": lateral_grid(s.n_lateral, s.lateral_max)}
    fixed = {"longitudinal_offset0": s.longitudinal, "t_final": s.t_final}
    data = {"sweep": {"name": "region_of_attraction", "batch_size": s.batch_size}}
    if s.configs:     # the maps are (configuration, controller) cases, not a cross product
        data.update(cases=[{"scenario": n, "controller": c} for n, c in roa_maps(s)],
                    grid=grid, fixed=fixed)
    else:
        data.update(grid={"controller": list(s.controllers), **grid},
                    fixed={"scenario": s.scenario, **fixed})
    return SweepSpec.from_mapping(data, allowed=SWEEP_KEYS, source="roa spec")


def _paired_cases(settings) -> list:
    """The (scenario, controller) arms of the paired runs with configurations: each
    configuration's own controller, its robot's LQR and NMPC (:data:`CONFIG_CONTROLLERS`)."""
    from wmr_symbolic.studies.sweep_controllers import CONFIG_CONTROLLERS
    return [{"scenario": u.name, "controller": c} for u in settings.configs
            for c in CONFIG_CONTROLLERS]


def _sobol(settings, name: str, samples: int) -> dict:
    return {"sweep": {"name": name, "seed": settings.seed, "batch_size": settings.batch_size,
                      "sampling": "sobol"},
            "random": {"samples": samples,
                       **{k: {"dist": "uniform", "low": v[0], "high": v[1]}
                          for k, v in MC_INPUTS.items()}}}


def montecarlo_spec(settings: ROASettings) -> SweepSpec:
    """The paired Monte Carlo sweep: ``mc_samples`` Sobol points over :data:`MC_INPUTS`, each
    run with every controller (one set of draws crossed with the controllers, so sample ``i``
    of every controller has the same plant, disturbance, observer gain and initial state)."""
    s = settings
    data = _sobol(s, "monte_carlo", s.mc_samples)
    if s.configs:     # every configuration with its own controller and its LQR, same design
        data["fixed"] = {"t_final": s.mc_t_final}
        data["cases"] = _paired_cases(s)
    else:
        data["grid"] = {"controller": list(s.controllers)}
        data["fixed"] = {"scenario": s.mc_scenario, "t_final": s.mc_t_final}
    return SweepSpec.from_mapping(data, allowed=SWEEP_KEYS, source="monte carlo spec")


def ablation_specs(settings: ROASettings) -> tuple:
    """The ablation sweeps: (scenarios, Monte Carlo design).

    The first runs every controller and variant of :data:`ABLATION_VARIANTS` on
    ``ablation_scenarios`` (with configurations: on each configuration) from the scenario's
    own pose over its own horizon; the second on the first ``ablation_samples`` points of the Monte
    Carlo design.  The variants are the cases of ``(observer, compensate_nominal)``.
    """
    s = settings
    variants = [{"observer": o, "compensate_nominal": c} for o, c in ABLATION_VARIANTS.values()]
    if s.configs:
        arms = _paired_cases(s)
        scen = {"sweep": {"name": "ablation_scenarios", "batch_size": ABLATION_SCENARIO_BATCH},
                "cases": [{**a, **v} for a in arms for v in variants]}
    else:
        scen = {"sweep": {"name": "ablation_scenarios", "batch_size": ABLATION_SCENARIO_BATCH},
                "cases": [{"scenario": sc, "controller": c, **v} for sc in s.ablation_scenarios
                          for c in s.controllers for v in variants]}
    mc = _sobol(s, "ablation", s.ablation_samples)
    if s.configs:
        mc["cases"] = [{**a, **v} for a in _paired_cases(s) for v in variants]
        mc["fixed"] = {"t_final": s.mc_t_final}
    else:
        mc["cases"] = [{"controller": c, **v} for c in s.controllers for v in variants]
        mc["fixed"] = {"scenario": s.mc_scenario, "t_final": s.mc_t_final}
    return (SweepSpec.from_mapping(scen, allowed=SWEEP_KEYS, source="ablation scenarios spec"),
            SweepSpec.from_mapping(mc, allowed=SWEEP_KEYS, source="ablation spec"))


#: Sweep keys that are run inputs of every compiled loop (they never change which loop a run
#: needs); :func:`loop_representatives` settles the others per distinct combination.
_RUN_INPUT_KEYS = frozenset({"heading_error0", "lateral_offset0", "longitudinal_offset0",
                             "slip_scale", "slip_frequency", "tau_d_scale", "tau_d_frequency",
                             "mass_scale", "inertia_scale", "observer_gain"})


def loop_representatives(inputs_list, *, configs=None) -> list:
    """One run's inputs per compiled loop that ``inputs_list`` needs, in first-use order.

    Two runs need the same loop exactly when their
    :func:`~wmr_symbolic.studies.robustness.loop_key` is equal (the key
    :func:`~wmr_symbolic.studies.robustness.run_closed_loop_batch` groups by).  Running each
    representative alone builds (and, with a build cache, compiles) every loop of the sweeps.

    Parameters
    ----------
    inputs_list : sequence of dict
        Sweep keys of :data:`~wmr_symbolic.studies.robustness.SWEEP_KEYS` per run.
    configs : sequence of UserScenario, optional
        As for :func:`~wmr_symbolic.studies.robustness.run_closed_loop_batch`.

    Returns
    -------
    list of dict
        The inputs of the first run of each loop.
    """
    seen, reps, known = set(), [], {}
    for inputs in inputs_list:
        # the runs of a design differ mostly in run inputs: settle each distinct rest once
        rest = tuple(sorted((k, repr(v)) for k, v in inputs.items() if k not in _RUN_INPUT_KEYS))
        if rest not in known:
            cfg, jit = scenario_config(inputs, configs=configs)
            known[rest] = loop_key(cfg, controller_name(inputs, configs=configs), jit)
        if known[rest] not in seen:
            seen.add(known[rest])
            reps.append(dict(inputs))
    return reps


#: Cost rank of a controller's compiled loop (build and compile time): the loops that take
#: longest are built first, so that the workers finish their builds at about the same time.
_BUILD_ORDER = ("nmpc", "learned", "designed", "configured", "paper", "lqr")


def _build_loops(specs, out, run_fn, sched, settings, quiet, command, build_cache) -> None:
    """Build every compiled loop the unfinished sweeps need, side by side on the workers.

    Without it the first batches of a controller reach both workers at once and both wait for
    one compile of the same loop, one loop after the other.  Here one run per loop
    (:func:`loop_representatives`) is submitted for every
    loop at once, the costliest first, and its row is discarded: the sweeps' rows come from
    their own batches, on workers that then hold the loops.  Only the runs the sweeps will
    execute count (a resumed study builds the loops of its missing runs); nothing to do
    serially."""
    from wmr_symbolic.engines.sweep_parts import code_hash, finished_runs, run_fn_name_of
    if sched == "serial":
        return
    todo = []
    name, code = run_fn_name_of(run_fn), code_hash(run_fn)
    for spec, sub in zip(specs, RUN_FOLDERS):
        done = finished_runs(out / sub, name, code)[1]      # what run_sweep will skip
        todo += [r.inputs for r in spec.runs() if r.run_id not in done]
    if not todo:
        return
    from wmr_symbolic.robot.model import build_model
    with scheduler_client(sched) as client:     # an unreachable scheduler fails first
        build_model(cache=build_cache)   # the configurations' critic designs need it
        reps = loop_representatives(todo, configs=settings.configs or None)
        rank = {c: i for i, c in enumerate(_BUILD_ORDER)}
        reps.sort(key=lambda r: rank.get(r.get("controller", ""), len(rank)))
        if not quiet:
            sys.stderr.write(f"{command}: building {len(reps)} compiled loops on the workers\n")
        client.gather(client.map(run_fn, [[r] for r in reps], pure=False))


def write_roa_reports(*, out_dir, settings: ROASettings | None = None, scheduler: str = "local",
                      workers: int | None = None, quiet: bool = False, command: str = "wmr roa",
                      build_cache=None):
    """Run (or resume) the region-of-attraction and Monte Carlo sweeps and write their reports.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder: the tables of :data:`RUN_FOLDERS` (reusing the folder resumes),
        ``roa.md``, ``roa.json``, ``roa_maps.png``, ``montecarlo.md``,
        ``montecarlo_sensitivity.png``, ``paired.md``, ``paired.json``,
        ``paired_cost_ecdf.png``.
    settings : ROASettings, optional
    scheduler : str
        ``"local"`` (one LocalCluster for both sweeps), ``"serial"`` or a scheduler address.
    workers : int, optional
        Workers of the LocalCluster (default: number of cores); only with ``"local"``.
    quiet : bool
        No progress on stderr.
    command : str
        Command named in the headers.
    build_cache : wmr_symbolic.core.cache.ResultCache, optional
        The LocalCluster's workers keep their compiled loops and load the derived model there
        (:func:`~wmr_symbolic.studies.robustness.sweep_run_function`); the tables do not depend
        on it.

    Returns
    -------
    (SweepResult, SweepResult, SweepResult, SweepResult)
        The ROA, paired Monte Carlo, ablation-scenario and ablation tables.
    """
    from wmr_symbolic.studies.roa_report import write_montecarlo_report, write_roa_report
    from wmr_symbolic.studies.robustness_report import write_paired_report
    settings = settings or ROASettings()
    if not isinstance(settings, ROASettings):
        raise WMRTypeError(f"settings: expected ROASettings, found {type(settings).__name__}")
    check_scheduler(scheduler, workers)
    specs = (roa_spec(settings), montecarlo_spec(settings), *ablation_specs(settings))
    probe_writable(out_dir)
    out = Path(out_dir)
    if not quiet:
        sys.stderr.write(f"{command}: {specs[0].n_runs} map runs ({len(roa_maps(settings))} "
                         f"maps) + {specs[1].n_runs} paired Monte Carlo runs + "
                         f"{specs[2].n_runs + specs[3].n_runs} ablation runs\n")
    results = []
    # a running scheduler is reached before anything is written (run_sweep); the nanny's
    # "worker still alive after 4 s, killing" at cluster shutdown is benign
    run_fn = sweep_run_function(build_cache, configs=settings.configs or None)
    with logger_level("distributed.nanny", logging.ERROR), shared_scheduler(
            scheduler, workers) as sched:
        _build_loops(specs, out, run_fn, sched, settings, quiet, command, build_cache)
        for spec, sub in zip(specs, RUN_FOLDERS):
            results.append(run_sweep(spec, run_fn, out_dir=out / sub,
                                     scheduler=sched, quiet=quiet,
                                     output_descriptions=OUTPUT_KEYS, command=command,
                                     vectorized=True))
    roa, mc, abl_scen, abl_mc = results
    files = write_roa_report(roa, out, settings=settings, command=command)
    files += write_montecarlo_report(mc, out, settings=settings, inputs=MC_INPUTS,
                                     command=command)
    from wmr_symbolic.core.cache import ResultCache   # J*_0 of the paired report kept there
    files += write_paired_report(mc, abl_scen, abl_mc, out, settings=settings, inputs=MC_INPUTS,
                                 variants=ABLATION_VARIANTS, command=command,
                                 store=build_cache if isinstance(build_cache, ResultCache)
                                 else None)
    if not quiet:
        sys.stderr.write(f"{command}: wrote {len(files)} report files into {out}\n")
    return roa, mc, abl_scen, abl_mc


def rerun_report(*, out_dir, run_id: str, quiet: bool = False, command: str = "wmr roa --rerun",
                 configs=()):
    """Rerun one run of ``out_dir`` (either table) by its id; write its plots and metrics.

    Parameters
    ----------
    out_dir : str or os.PathLike
        A ``wmr roa`` output folder.
    run_id : str
        Id of a run in one of the tables of :data:`RUN_FOLDERS`.
    configs : tuple of UserScenario
        The configurations of a ``wmr roa --config`` folder (the same files).

    Returns
    -------
    pathlib.Path
        ``out_dir/rerun/<run_id>/`` with the trajectory figures and ``metrics.json`` of
        :func:`wmr_symbolic.studies.simulate.write_scenario` (the inputs are in its config).

    Raises
    ------
    ConfigError
        No such run in either table.
    """
    from wmr_symbolic.core.artifacts import staged_output
    from wmr_symbolic.studies.robustness import rerun
    from wmr_symbolic.studies.simulate import write_scenario
    out = Path(out_dir)
    if not isinstance(run_id, str) or not run_id:
        raise ConfigError(f"--rerun: expected a run id, found {run_id!r}")
    errors = []
    for sub in RUN_FOLDERS:
        try:
            inputs, result = rerun(out / sub, run_id, configs=tuple(configs) or None)
        except ConfigError as exc:
            errors.append(str(exc))
            continue
        probe_writable(out / "rerun")
        with staged_output(out / "rerun") as stage:
            write_scenario(stage, result, prefix=f"{run_id}/", command=command, save_result=False)
        if not quiet:
            shown = ", ".join(f"{k} = {v}" for k, v in inputs.items())
            sys.stderr.write(f"{command}: run {run_id} ({shown}): status {result.status}; "
                             f"wrote {out / 'rerun' / run_id}\n")
        return out / "rerun" / run_id
    raise ConfigError(f"--rerun: expected the id of a run in {str(out)!r}, found {run_id!r} "
                      f"({'; '.join(errors)})")
