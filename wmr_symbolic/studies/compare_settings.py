"""The settings of the comparison, one dataclass per concern.

:class:`ProblemSettings` discretises the benchmark problem and its optimum ``J*``;
:class:`RHCSettings` is the receding-horizon NMPC of the comparison; :class:`StudyGrid` says
where the comparison looks (initial poses, value-function slices, HJB samples, the horizon
study); :class:`CompareSettings` holds one of each (``CompareSettings()`` is the default
comparison).  The run itself (worker processes, the result cache) is given to
:func:`wmr_symbolic.studies.compare_run.run_compare`, not set here: it does not change a
number.

``compare.json`` records the settings under the flat names of :data:`FLAT_NAMES`
(:meth:`CompareSettings.to_json`, inverse :meth:`CompareSettings.from_json`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from wmr_symbolic.core.checks import as_array, check_keys, check_real
from wmr_symbolic.core.errors import ParameterError, WMRTypeError
from wmr_symbolic.engines.nmpc import AVAILABLE_SOLVERS

__all__ = ["EXTRA_POSES", "ProblemSettings", "RHCSettings", "StudyGrid", "CompareSettings",
           "FLAT_NAMES"]

#: Initial poses tried besides the scenario's own (x_M, y_M, theta) [m, m, rad]: the 8 corners
#: and the centre of the box x_M in [-0.75, -0.15] m, y_M in [-0.3, 0.3] m, theta in [-0.4, 0.4]
#: rad (``pose_set.candidate_poses``; at theta = 0 these positions put the tracked point's error
#: e_p on the (e_p1, e_p2) range of the learned preset's extrapolation box).  Each pose is
#: verified on line_nominal, circle_nominal and switch_nominal by ``pose_set.check_pose``
#: (feasible side of kappa's singular set, J*(2T) and J*(h/2) within the tolerances of
#: ``wmr_symbolic.studies.pose_set``); rerun with ``pose_set.select_poses``, tested by
#: tests/test_pose_set.py.
EXTRA_POSES = ((-0.75, -0.3, -0.4), (-0.75, -0.3, 0.4), (-0.75, 0.3, -0.4), (-0.75, 0.3, 0.4),
               (-0.15, -0.3, -0.4), (-0.15, -0.3, 0.4), (-0.15, 0.3, -0.4), (-0.15, 0.3, 0.4),
               (-0.45, 0.0, 0.0))


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


def _check_bool(obj, *names):
    for nm in names:
        if not isinstance(getattr(obj, nm), bool):
            raise WMRTypeError(f"{nm}: expected a bool, found {getattr(obj, nm)!r}")


def _check_multiple(value: float, unit: float, name: str, unit_name: str) -> None:
    n = value / unit
    if abs(n - round(n)) > 1e-9 * n:
        raise ParameterError(f"{name}: expected an integer multiple of {unit_name} = "
                             f"{unit:g} s, found {value:g} s")


@dataclass(frozen=True, kw_only=True)
class ProblemSettings:
    """Discretisation of the benchmark problem and of its optimum ``J*`` (validated).

    Attributes
    ----------
    interval : float
        Shooting interval ``h`` of ``J*`` and sampling period of the receding horizon [s].
    substeps : int
        RK4 steps per interval in the prediction model.
    tol : float
        NLP tolerance (``J*`` and the ``"exact"`` receding horizon).
    eps : float
        Weight of ``theta`` and ``t`` in the OCP state weight
        (:mod:`wmr_symbolic.studies.benchmark_problem`).
    gap_check : bool
        Solve ``J*`` at ``h/2`` and ``h/4`` too: the discretisation gap ``J*(h) - J*(h/2)``
        and ``J*₀``, the limit ``h -> 0`` (Richardson), against which the comparison rates
        every controller that acts continuously (every scored pose).
    compile_j_star : bool
        Solve ``J*`` with the shooting interval and its derivatives compiled to C
        (:func:`wmr_symbolic.engines.interval.compiled_interval`, built once for the shared
        prediction model ``BenchmarkModel.F_w`` of every built-in scenario and kept in the
        cache) instead of CasADi's virtual machine: it pays from a few solves of the
        300-interval problem on.  The values agree to rounding (1e-16 relative), not bit for
        bit, so the choice is part of the ``J*`` cache key.
    """

    interval: float = 0.1
    substeps: int = 2
    tol: float = 1e-8
    eps: float = 1e-9
    gap_check: bool = True
    compile_j_star: bool = True

    def __post_init__(self):
        for nm in ("interval", "tol", "eps"):
            _set(self, nm, check_real(getattr(self, nm), nm, positive=True))
        _set(self, "substeps", int(check_real(self.substeps, "substeps", positive=True,
                                              integer=True)))
        _check_bool(self, "gap_check", "compile_j_star")


@dataclass(frozen=True, kw_only=True)
class RHCSettings:
    """The receding-horizon NMPC of the comparison (validated).

    Attributes
    ----------
    horizon : float
        Prediction horizon [s] (LQR terminal cost); an integer multiple of
        :attr:`ProblemSettings.interval` (checked by :class:`CompareSettings`).
    mode : str
        ``"rti"`` (default: the real-time iteration, one Gauss-Newton QP per sample,
        :mod:`wmr_symbolic.engines.rti`) or ``"exact"`` (the NLP of every sample solved to
        convergence by ``solver``).
    solver : str
        NLP solver of the ``"exact"`` mode (``J*`` always uses IPOPT).
    """

    horizon: float = 2.0
    mode: str = "rti"
    solver: str = "ipopt"

    def __post_init__(self):
        _set(self, "horizon", check_real(self.horizon, "horizon", positive=True))
        if self.mode not in ("rti", "exact"):
            raise ParameterError(f"mode: expected 'rti' or 'exact', found {self.mode!r}")
        if self.solver not in AVAILABLE_SOLVERS:
            raise ParameterError(f"solver: expected one of {AVAILABLE_SOLVERS}, found "
                                 f"{self.solver!r}")


@dataclass(frozen=True, kw_only=True)
class StudyGrid:
    """Where the comparison looks: initial poses, slices, HJB samples, the horizon study.

    Attributes
    ----------
    extra_poses : tuple of (float, float, float)
        Initial poses [m, m, rad] besides the scenario's own.
    hjb_samples : int
        Number of sampled states for the HJB residual statistics.
    slice_points : int
        Points per value-function slice (0 disables the slices).
    seed : int
        Seed of the HJB sample set.
    study_scenario : str or None
        Scenario whose report gets the horizon and sample-time study of the NMPC
        (:func:`wmr_symbolic.studies.compare_study.horizon_study`); None: no study.
    study_horizons, study_samples : tuple of float
        Horizons H and sample times h of the study [s] (pairs with H a multiple of h).
    study_t_final : float
        Closed-loop horizon of the study runs [s]; a multiple of every sample time.
    """

    extra_poses: tuple = EXTRA_POSES
    hjb_samples: int = 400
    slice_points: int = 7
    seed: int = 0
    study_scenario: str | None = "line_nominal"
    study_horizons: tuple = (0.4, 1.0, 2.0, 4.0)
    study_samples: tuple = (0.05, 0.1, 0.2)
    study_t_final: float = 10.0

    def __post_init__(self):
        _set(self, "hjb_samples", int(check_real(self.hjb_samples, "hjb_samples", positive=True,
                                                 integer=True)))
        for nm in ("slice_points", "seed"):
            _set(self, nm, int(check_real(getattr(self, nm), nm, nonnegative=True,
                                          integer=True)))
        for nm in ("study_horizons", "study_samples"):
            _set(self, nm, tuple(check_real(v, nm, positive=True) for v in getattr(self, nm)))
        _set(self, "study_t_final", check_real(self.study_t_final, "study_t_final",
                                               positive=True))
        for h in self.study_samples:
            n = self.study_t_final / h
            if abs(n - round(n)) > 1e-9 * n:
                raise ParameterError(f"study_samples: expected divisors of study_t_final = "
                                     f"{self.study_t_final:g} s, found {h:g} s")
        if self.study_scenario is not None and not isinstance(self.study_scenario, str):
            raise WMRTypeError(f"study_scenario: expected a scenario name or None, found "
                               f"{self.study_scenario!r}")
        _set(self, "extra_poses", tuple(
            tuple(float(v) for v in as_array(pose, f"extra_poses[{i}]", (3,)))
            for i, pose in enumerate(self.extra_poses)))


#: Flat name of each setting in ``compare.json`` -> (part of :class:`CompareSettings`, field).
FLAT_NAMES = {
    "interval": ("problem", "interval"), "substeps": ("problem", "substeps"),
    "rhc_horizon": ("rhc", "horizon"), "rhc_mode": ("rhc", "mode"),
    "solver": ("rhc", "solver"), "tol": ("problem", "tol"), "eps": ("problem", "eps"),
    "extra_poses": ("grid", "extra_poses"), "hjb_samples": ("grid", "hjb_samples"),
    "slice_points": ("grid", "slice_points"), "gap_check": ("problem", "gap_check"),
    "seed": ("grid", "seed"), "study_scenario": ("grid", "study_scenario"),
    "study_horizons": ("grid", "study_horizons"), "study_samples": ("grid", "study_samples"),
    "study_t_final": ("grid", "study_t_final"), "compile_j_star": ("problem", "compile_j_star"),
}


@dataclass(frozen=True, kw_only=True)
class CompareSettings:
    """Settings of the comparison: the problem, the receding horizon and the grid.

    ``CompareSettings()`` is the comparison of ``wmr compare``; change one concern with e.g.
    ``CompareSettings(grid=StudyGrid(slice_points=0))``.

    Attributes
    ----------
    problem : ProblemSettings
        The benchmark problem's discretisation and ``J*``.
    rhc : RHCSettings
        The receding-horizon NMPC (its horizon a multiple of ``problem.interval``).
    grid : StudyGrid
        Initial poses, slices, HJB samples and the horizon study.
    """

    problem: ProblemSettings = field(default_factory=ProblemSettings)
    rhc: RHCSettings = field(default_factory=RHCSettings)
    grid: StudyGrid = field(default_factory=StudyGrid)

    def __post_init__(self):
        for nm, cls in (("problem", ProblemSettings), ("rhc", RHCSettings), ("grid", StudyGrid)):
            if not isinstance(getattr(self, nm), cls):
                raise WMRTypeError(f"{nm}: expected {cls.__name__}, found "
                                   f"{type(getattr(self, nm)).__name__}")
        _check_multiple(self.rhc.horizon, self.problem.interval, "rhc.horizon",
                        "problem.interval")

    def to_json(self) -> dict:
        """The settings under their flat names (:data:`FLAT_NAMES`, in that order)."""
        return {flat: getattr(getattr(self, part), name)
                for flat, (part, name) in FLAT_NAMES.items()}

    @classmethod
    def from_json(cls, values: dict) -> "CompareSettings":
        """Inverse of :meth:`to_json` (missing names take their defaults).

        Raises
        ------
        ConfigError
            If a name is not one of :data:`FLAT_NAMES`.
        """
        check_keys(values, FLAT_NAMES, "settings", what="setting")
        parts: dict = {"problem": {}, "rhc": {}, "grid": {}}
        for flat, v in values.items():
            part, name = FLAT_NAMES[flat]
            parts[part][name] = tuple(map(tuple, v)) if flat == "extra_poses" else (
                tuple(v) if isinstance(v, list) else v)
        return cls(problem=ProblemSettings(**parts["problem"]), rhc=RHCSettings(**parts["rhc"]),
                   grid=StudyGrid(**parts["grid"]))
