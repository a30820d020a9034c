"""The compiled NMPC closed loop of a comparison scenario, and its speed against the Python loop.

:func:`compiled_rhc_loop` builds, for a scenario of the comparison, the closed loop of
:func:`wmr_symbolic.studies.compare.rhc_closed_loop` (``settings.rhc.mode = "rti"``) as a
:class:`~wmr_symbolic.robot.nmpc_loop.NMPCLoop`: the same prediction model, weights, horizon,
singularity bound (:func:`~wmr_symbolic.studies.compare.rhc_settings`), LQR warm start of the
first sample and sampled plant (:func:`~wmr_symbolic.robot.held_plant.held_plant_rhs`, whose
run input ``theta`` is the plant, disturbance, observer gain, torque bound and compensation of
``d_nominal`` of a run),
compiled once, any number of runs per call: the scenario's own plant from other poses
(:meth:`CompiledRHC.run`) or configurations that share its compile key, each with its own
plant draw (:meth:`CompiledRHC.run_configs`, :func:`nmpc_compile_key`).  :func:`bench_nmpc`
measures both loops in one process on the same poses: runs per CPU second (one core) of
``t_final`` runs at ``1 / interval`` Hz, and the largest relative difference of their costs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from numbers import Integral

import numpy as np

from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.engines.rti_compiled import CompiledRTI, CompiledRTISettings
from wmr_symbolic.robot.batch_inputs import N_THETA, compile_key
from wmr_symbolic.robot.held_plant import HeldPlantRHS, held_plant_rhs, held_theta
from wmr_symbolic.robot.nmpc_loop import NMPCLoop, NMPCRun
from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import (
    BenchmarkModel,
    LQRDesign,
    benchmark_model,
    lqr_design,
    lqr_guess,
    lqr_rollout_function,
    singularity_bound,
)
from wmr_symbolic.studies.compare import _scored_config, rhc_closed_loop, rhc_settings
from wmr_symbolic.studies.compare_settings import CompareSettings

__all__ = ["CompiledRHC", "compiled_rhc_loop", "nmpc_compile_key", "bench_nmpc"]


def nmpc_compile_key(cfg: ScenarioConfig) -> ScenarioConfig:
    """What the compiled NMPC loop of ``cfg`` is built from: two configurations share one loop
    exactly when their keys are equal.

    The batched loop's :func:`~wmr_symbolic.robot.batch_inputs.compile_key` (every run input
    reset, ``compensate_nominal`` too: a run input of the held plant), with
    ``controller.kappa_margin`` kept (it is the singularity bound of the NMPC's OCP,
    compile-time there), ``t_final`` kept (the loop folds a fixed number of samples) and
    the whole reference kept (the prediction model, the LQR tail and the sampled plant are
    built for it).
    """
    if not isinstance(cfg, ScenarioConfig):
        raise WMRTypeError(f"cfg: expected ScenarioConfig, found {type(cfg).__name__}")
    key = compile_key(cfg)
    return replace(key, t_final=cfg.t_final, reference=cfg.reference,
                   controller=replace(key.controller, kappa_margin=cfg.controller.kappa_margin))


@dataclass(frozen=True, kw_only=True, eq=False)
class CompiledRHC:
    """The compiled NMPC closed loop of one scenario (:func:`compiled_rhc_loop`).

    Attributes
    ----------
    config : ScenarioConfig
        The scenario the loop was built for (``compensate_nominal = True`` when scored).
    loop : NMPCLoop
    rollout : casadi.Function
        The LQR closed loop on the prediction model that gives the first iterate.
    plant : HeldPlantRHS
        The sampled plant (its ``initial`` gives ``z0`` for a run's ``d_hat(0)`` and theta).
    lower : float
        The singularity bound on ``e_p1`` (:func:`singularity_bound`).
    """

    config: ScenarioConfig
    loop: NMPCLoop
    rollout: object
    plant: HeldPlantRHS
    lower: float

    @property
    def observer(self):
        """The scenario's observer (its own gain; ``eta0_for`` as the Python loop uses it)."""
        return self.plant.observer

    def run(self, poses, *, theta=None) -> list[NMPCRun]:
        """The closed loops from the initial poses ``poses`` (R, 3) (the scenario's wheel speeds
        and ``d_hat(0)``), as ``rhc_closed_loop(pose0=...)`` runs them.

        ``theta`` (R, N_THETA): the run inputs of each run
        (:data:`~wmr_symbolic.robot.batch_inputs.THETA_SLICES`); default the scenario's own
        (:func:`~wmr_symbolic.robot.held_plant.held_theta`) for every run.
        """
        poses = np.atleast_2d(np.asarray(poses, dtype=float))
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ParameterError(f"poses: expected shape (R, 3), found {poses.shape}")
        R, c = poses.shape[0], self.config
        if theta is None:
            theta = np.tile(held_theta(c), (R, 1))
        xp0 = np.hstack([poses, np.tile(c.wheel_speeds0, (R, 1))])
        return self._run(xp0, np.tile(c.d_hat0, (R, 1)), theta)

    def run_configs(self, configs) -> list[NMPCRun]:
        """One run per configuration: its pose, wheel speeds, ``d_hat(0)`` and run inputs
        ``theta`` (plant, disturbance, observer gain, torque bound, compensation of
        ``d_nominal``).

        Raises
        ------
        ConfigError
            A configuration whose :func:`nmpc_compile_key` is not this loop's.
        """
        configs = list(configs)
        key = nmpc_compile_key(self.config)
        for i, c in enumerate(configs):
            if nmpc_compile_key(c) != key:
                raise ConfigError(f"configs[{i}] ({getattr(c, 'name', c)!r}): expected the "
                                  f"compile-time settings of this NMPC loop ({self.config.name}), "
                                  "found different ones")
        if not configs:
            return []
        xp0 = np.array([np.r_[c.pose0, c.wheel_speeds0] for c in configs])
        return self._run(xp0, np.array([c.d_hat0 for c in configs]),
                         np.array([held_theta(c) for c in configs]))

    def _run(self, xp0, d_hat0, theta) -> list[NMPCRun]:
        lp, R = self.loop, xp0.shape[0]
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (R, N_THETA):
            raise ParameterError(f"theta: expected shape ({R}, {N_THETA}), found {theta.shape}")
        z0s, zbs = [], []
        for i in range(R):
            z0, x0 = (np.array(a).ravel() for a in self.plant.initial(xp0[i], d_hat0[i],
                                                                      theta[i]))
            s0 = np.r_[x0, xp0[i, 2], 0.0]
            X, U = lqr_guess(self.rollout, s0, h=lp.sample, lower=self.lower)
            z0s.append(z0)
            zbs.append(lp.rti.iterate(x=X, u=U))
        return lp.run(z0=np.array(z0s), zbar0=np.array(zbs), params=[theta])


def compiled_rhc_loop(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                      settings: CompareSettings, width: int = 1, t_final: float | None = None,
                      scored: bool = True, build_cache=None,
                      compile: bool = True) -> CompiledRHC:
    """The NMPC closed loop of ``rhc_closed_loop`` for ``cfg``, compiled (see the module).

    Parameters
    ----------
    cfg, bm, design, settings
        As for :func:`~wmr_symbolic.studies.compare.rhc_closed_loop` (``settings.rhc.mode``
        must be ``"rti"``).
    width : int
        Runs per call of the compiled function.
    t_final : float, optional
        Length of a run [s] (default ``cfg.t_final``).
    scored : bool
        True: ``compensate_nominal`` forced on, as the comparison scores every loop; False:
        ``cfg`` as given (the sweeps, whose ablation may turn it off).
    build_cache : BuildCache or ResultCache, optional
    compile : bool
        Compile the loop (default); False: the same graph in CasADi's virtual machine.

    Returns
    -------
    CompiledRHC
    """
    if settings.rhc.mode != "rti":
        raise ParameterError(f"settings.rhc.mode: expected 'rti' (the compiled loop is the real-"
                             f"time iteration), found {settings.rhc.mode!r}")
    if not isinstance(scored, bool):
        raise WMRTypeError(f"scored: expected a bool, found {scored!r}")
    c = cfg if t_final is None else replace(cfg, t_final=float(t_final))
    if scored:
        c = _scored_config(c)
    h = settings.problem.interval
    nmpc = rhc_settings(cfg=c, settings=settings)
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    rti = CompiledRTI(F=bm.F_w, Q=bm.Q_aug, R=c.controller.R, P_terminal=P_aug,
                      settings=CompiledRTISettings.from_rti(nmpc))
    plant = held_plant_rhs(c)
    loop = NMPCLoop(rti=rti, rhs=plant.rhs, w=bm.w, P=design.P, sample=h, dt_sim=c.dt,
                    t_final=c.t_final, actuator=c.controller.actuator, width=width,
                    build_cache=build_cache, compile=compile)
    rollout = lqr_rollout_function(bm, design, N=nmpc.intervals, h=h,
                                   substeps=settings.problem.substeps)
    return CompiledRHC(config=c, loop=loop, rollout=rollout, plant=plant,
                       lower=singularity_bound(c)[0])


def bench_nmpc(*, n_runs: int = 16, t_final: float = 10.0, width: int = 1,
               scenario: str = "circle_disturbed", build_cache=None) -> dict:
    """Runs per second per core of the NMPC closed loop: the Python RTI loop and the compiled one.

    Both run the comparison's receding horizon (real-time iteration, 10 Hz by default) of the
    built-in ``scenario`` over ``t_final`` seconds from the same ``n_runs`` initial poses (the
    scenario's pose with headings -0.5 ... +0.5 rad added), after one warm-up run each (the
    builds and compilations are timed apart).

    Returns
    -------
    dict
        ``python`` and ``compiled``: ``runs_per_s`` (wall clock), ``runs_per_cpu_s`` (CPU time
        of this process: per core, insensitive to other load on the machine),
        ``build_s``; ``compiled_draws``: the compiled loop on the same poses with a plant draw
        per run (mass factors 0.8 ... 1.2, inertia 1.2 ... 0.8: run inputs of the one compiled
        loop), ``runs_per_s``, ``runs_per_cpu_s`` and ``statuses``; ``speedup_cpu`` (compiled /
        python, per CPU second); ``cost_rel_diff_max``
        (largest |J_compiled / J_python - 1| over the runs both finished); ``statuses`` of both;
        ``n_runs``, ``t_final``, ``samples``, ``width``.
    """
    for nm, v in (("n_runs", n_runs), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, Integral) or v < 1:
            raise ParameterError(f"{nm}: expected an integer >= 1, found {v!r}")
    if scenario not in BUILTIN:
        raise ParameterError(f"scenario: expected one of {sorted(BUILTIN)}, found {scenario!r}")
    cfg = replace(BUILTIN[scenario], t_final=float(t_final))
    st = CompareSettings()
    bm, design = benchmark_model(cfg), lqr_design(cfg)
    poses = [(cfg.pose0[0], cfg.pose0[1], cfg.pose0[2] + a)
             for a in np.linspace(-0.5, 0.5, n_runs)]
    # the Python loop (rhc_closed_loop with a cache: the controller and plant built once)
    memo: dict = {}
    t0 = time.perf_counter()
    rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=st, pose0=poses[0], cache=memo,
                    store=build_cache)
    py_build = time.perf_counter() - t0
    c0, w0 = time.process_time(), time.perf_counter()
    py = [rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=st, pose0=p, cache=memo,
                          store=build_cache) for p in poses]
    py_cpu, py_wall = time.process_time() - c0, time.perf_counter() - w0
    # the compiled loop
    t0 = time.perf_counter()
    comp = compiled_rhc_loop(cfg=cfg, bm=bm, design=design, settings=st, width=width,
                             build_cache=build_cache)
    comp.run(poses[:1])
    cc_build = time.perf_counter() - t0
    c0, w0 = time.process_time(), time.perf_counter()
    cc = comp.run(poses)
    cc_cpu, cc_wall = time.process_time() - c0, time.perf_counter() - w0
    # the compiled loop over plant draws: mass and inertia factors 0.8 ... 1.2, one per run
    draws = [replace(comp.config, pose0=p, plant_scale=(("m_G", f), ("m_w", f), ("I_G", g)))
             for p, f, g in zip(poses, np.linspace(0.8, 1.2, n_runs),
                                np.linspace(1.2, 0.8, n_runs))]
    c0, w0 = time.process_time(), time.perf_counter()
    cd = comp.run_configs(draws)
    cd_cpu, cd_wall = time.process_time() - c0, time.perf_counter() - w0
    diffs = [abs(b.cost / a.cost - 1.0) for a, b in zip(py, cc)
             if a.cost is not None and b.cost is not None]
    return {"python": {"runs_per_s": n_runs / py_wall, "runs_per_cpu_s": n_runs / py_cpu,
                       "build_s": py_build},
            "compiled": {"runs_per_s": n_runs / cc_wall, "runs_per_cpu_s": n_runs / cc_cpu,
                         "build_s": cc_build},
            "compiled_draws": {"runs_per_s": n_runs / cd_wall, "runs_per_cpu_s": n_runs / cd_cpu,
                               "statuses": [r.status for r in cd]},
            "speedup_cpu": py_cpu / cc_cpu,
            "cost_rel_diff_max": max(diffs) if diffs else None,
            "statuses": {"python": [r.status for r in py], "compiled": [r.status for r in cc]},
            "n_runs": n_runs, "t_final": float(t_final),
            "samples": int(round(t_final / st.problem.interval)), "width": width,
            "scenario": scenario}
