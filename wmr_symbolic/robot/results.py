"""Closed-loop results: a documented object with metrics, save/load (NPZ + JSON) and plots
(:class:`SimulationResult`), and the outcome of the batched loop's runs (:class:`BatchResult`)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wmr_symbolic.core.artifacts import read_result_files, result_files
from wmr_symbolic.core.errors import NumericalFailure
from wmr_symbolic.engines.evaluate import NumpyFunction
from wmr_symbolic.robot.outcome import CONVERGENCE_RADIUS, OUTCOME_TEXT, run_outcome
from wmr_symbolic.robot.plant import MONITOR_BLOCKS, XP, saturated, state_layout

#: Time buckets of a plotted line (:func:`envelope_indices`): a figure 7 in wide at 90 dpi has
#: 630 pixel columns, so 2000 buckets keep every column's extremes.
PLOT_BUCKETS = 2000
#: Up to this many critic weights :meth:`SimulationResult.plot_weights` names every one.
LEGEND_WEIGHTS = 20


def envelope_indices(*ys, buckets: int = PLOT_BUCKETS) -> np.ndarray:
    """Sample indices that draw the same lines as all samples, at a figure's resolution.

    The first and last sample and, in each of ``buckets`` equal runs of samples, those where
    any of ``ys`` (1-D arrays of one length) is smallest or largest, in time order (the
    min/max envelope that a line chart rasterises; a run at 1 kHz over 30 s has 30,001 samples
    per line, which takes Agg long to draw).  Fewer than ``2 * buckets`` samples are
    all kept.

    Returns
    -------
    numpy.ndarray of int
    """
    n = len(ys[0])
    if n <= 2 * buckets:
        return np.arange(n)
    size = -(-n // buckets)
    idx = [np.array([0, n - 1])]
    for y in ys:
        y = np.asarray(y, dtype=float)
        pad = np.concatenate([y, np.full(size * buckets - n, y[-1])]).reshape(buckets, size)
        start = np.arange(buckets) * size
        idx += [start + pad.argmin(axis=1), start + pad.argmax(axis=1)]
    out = np.unique(np.concatenate(idx))
    return out[out < n]


def _degree(label: str) -> int:
    """Total degree of a monomial label (``x1^2*x3`` -> 3)."""
    return sum(int(p.split("^")[1]) if "^" in p else 1 for p in label.split("*"))


def _line(ax, t, y, *args, **kwargs):
    """``ax.plot`` of the :func:`envelope_indices` samples of ``(t, y)``."""
    k = envelope_indices(y)
    return ax.plot(t[k], y[k], *args, **kwargs)

#: The quantities a stopped run did not reach: its reports show "—" for them
#: (:func:`reached_metrics`); ``metrics.json`` keeps their values over the valid samples.
UNREACHED_WHEN_STOPPED = ("convergence_time", "final_error", "rms_error_after_convergence",
                          "max_error_after_convergence", "running_cost", "peak_torque",
                          "saturation_time", "observer_error_rms", "observer_error_rms_last_10s")

METRIC_KEYS = {
    "status": "'ok' (reached t_final without numerical failure) or the failure cause "
              "(non_finite_state, singular_kappa; torque_bound only with controller.actuator "
              "= 'stop')",
    "outcome": "what the reports call success: " + OUTCOME_TEXT
               + " (wmr_symbolic.robot.outcome.run_outcome)",
    "failure": "message of the failure (time, place, cause) or null",
    "t_end": "last valid simulated time [s]",
    "convergence_time": f"first time after which |e_p| stays below {CONVERGENCE_RADIUS:g} m [s]; "
                        "null if never (or if the run stopped)",
    "final_error": "|e_p| at the last valid sample [m]",
    "rms_error_after_convergence": "RMS of |e_p| after convergence_time [m]; null if never",
    "max_error_after_convergence": "max of |e_p| after convergence_time [m]; null if never",
    "running_cost": "int_0^T x'Qx + u_r'Ru_r dt of this run as configured (up to the last valid "
                    "sample); the compare's J adds x(T)'Px(T) and runs with compensate_nominal "
                    "= true",
    "peak_torque": "max |tau_i| of the applied torque over the valid samples [N m] (at most "
                   "controller.torque_bound)",
    "saturation_time": "time the actuator spent at its bound [s]: dt times the number of steps "
                       "between valid samples that start with max |tau_i| >= "
                       "controller.torque_bound (the controller's torque clipped; 0 with "
                       "controller.actuator = 'stop' before the run stops)",
    "observer_error_rms": "RMS of |d_hat - d| over the run [m/s^2] (d known in simulation)",
    "observer_error_rms_last_10s": "RMS of |d_hat - d| over the last 10 s [m/s^2]",
    "final_weights": "critic weights W at the end (in the order of the critic's basis, "
                     "config.controller.critic; see wmr_symbolic.robot.critic)",
    "wall_time": "wall-clock time of the closed-loop integration [s]",
    "realtime_factor": "simulated seconds per wall-clock second",
    "method": "integrator: rk4 (fixed step) or cvodes",
    "dt": "fixed step [s]",
}


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Result of one closed-loop run.

    Arrays have one row per sample ``t = 0, dt, ..., t_end`` (K samples); controller outputs are
    given at the same samples (the last sample repeats the previous controller output).

    Attributes
    ----------
    name : str
        Scenario name.
    t : ndarray (K,)
        Time [s].
    xp : ndarray (K, 5)
        Plant state (x_M, y_M, θ, φ̇_R, φ̇_L).
    W : ndarray (K, N)
        Critic weights (N = the size of the critic's basis, ``config["controller"]["critic"]``).
    eta : ndarray (K, 2)
        Observer state.
    J : ndarray (K,)
        Accumulated cost.
    x : ndarray (K, 4)
        Error state (e_p, x2).
    tau, u_r, d_hat, d : ndarray (K, 2)
        Applied torque (after the actuator, ``controller.actuator``), optimal part,
        disturbance estimate, and the true value the observer
        estimates: the lumped disturbance d of (6), or d − d_nominal when the controller
        compensates d_nominal from the model.
    ref : ndarray (K, 6)
        Reference (x_T, y_T, ẋ_T, ẏ_T, ẍ_T, ÿ_T).
    pose_rate : ndarray (K, 3)
        (ẋ_M, ẏ_M, θ̇).
    status : str
        ``"ok"`` or the failure cause; see :data:`METRIC_KEYS`.
    metrics : dict
        See :data:`METRIC_KEYS`.
    config : dict
        The scenario configuration.
    """

    name: str
    t: np.ndarray
    xp: np.ndarray
    W: np.ndarray
    eta: np.ndarray
    J: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    u_r: np.ndarray
    d_hat: np.ndarray
    d: np.ndarray
    ref: np.ndarray
    pose_rate: np.ndarray
    status: str
    metrics: dict
    config: dict = field(repr=False)

    ARRAYS = ("t", "xp", "W", "eta", "J", "x", "tau", "u_r", "d_hat", "d", "ref", "pose_rate")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_run(cls, *, loop, Z, MON, wall_time, method):
        cfg = loop.config
        K_all = Z.shape[1]
        t = np.arange(K_all) * cfg.dt
        K, failure = check_failures(t=t, Z=Z, MON=MON, config=cfg)
        Z = Z[:, :K]
        t = t[:K]
        M = MON[:, :K]
        if M.shape[1] < K:   # controller output at the final sample: repeat the last one
            M = np.hstack([M, M[:, -1:]])
        def mapped(f, shared=()):
            # f over the K samples (the inputs at ``shared`` are the same for every sample),
            # evaluated on numpy arrays
            return NumpyFunction(f.map(K, [i in shared for i in range(f.n_in())],
                                       [False] * f.n_out()))

        ref, sr, sa, td = mapped(loop.fns.signals)(t)
        p_true = cfg.plant_params.vector()
        lay = state_layout(loop.layout.n_weights)
        xp = Z[lay.xp]
        d = mapped(loop.model.d, shared=(5,))(xp, ref, sr, sa, td, p_true)[0]
        if cfg.controller.compensate_nominal:
            # the observer estimates only what the model does not know: d − d_nominal
            d = d - mapped(loop.model.d_nominal, shared=(2,))(xp, ref, cfg.params.vector())[0]
        pose_rate = mapped(loop.model.pose_rate, shared=(2,))(xp, sr, p_true)[0]
        mb = MONITOR_BLOCKS
        res = dict(t=t, xp=xp.T, W=Z[lay.W].T, eta=Z[lay.eta].T, J=Z[lay.J], x=M[mb["x"]].T,
                   tau=M[mb["tau"]].T, u_r=M[mb["u_r"]].T, d_hat=M[mb["d_hat"]].T, d=d.T,
                   ref=ref.T, pose_rate=pose_rate.T)
        status = "ok" if failure is None else failure.cause
        metrics = compute_metrics(res, status=status, failure=failure, wall_time=wall_time,
                                  method=method, dt=cfg.dt,
                                  torque_bound=cfg.controller.torque_bound)
        return cls(name=cfg.name, status=status, metrics=metrics, config=cfg.to_dict(), **res)

    # ------------------------------------------------------------------ save / load
    def save(self, path) -> tuple[Path, Path]:
        """Write ``<path>.npz`` (arrays) and ``<path>.json`` (name, status, metrics, config)."""
        npz, js = result_files(path)
        np.savez(npz, **{k: getattr(self, k) for k in self.ARRAYS})
        js.write_text(json.dumps({"name": self.name, "status": self.status, "metrics": self.metrics,
                                  "config": self.config, "arrays": list(self.ARRAYS)},
                                 indent=2, sort_keys=True, allow_nan=False) + "\n")
        return npz, js

    @classmethod
    def load(cls, path) -> "SimulationResult":
        """Load a result written by :meth:`save` (``path`` with or without suffix)."""
        meta, npz, _ = read_result_files(path)
        with np.load(npz) as data:
            arrays = {k: data[k] for k in cls.ARRAYS}
        return cls(name=meta["name"], status=meta["status"], metrics=meta["metrics"],
                   config=meta["config"], **arrays)

    # ------------------------------------------------------------------ plots
    # Every axis names its quantity and unit, every drawn line is in a legend; the figures use
    # matplotlib's constrained layout, so labels and legends stay inside the (fixed) figure size.
    def plot_trajectory(self, ax=None):
        """xy trajectory of the tracked point and of M against the reference (Figures 3/5).

        Draws into ``ax``, or into a new :class:`matplotlib.figure.Figure` (``ax.figure``; not
        registered with pyplot: save it, or show it as the last expression of a notebook cell).
        """
        from wmr_symbolic.core.artifacts import new_figure
        ax = ax or new_figure(figsize=(5.5, 5), layout="constrained").subplots()
        L = self.config["params"]["L"]
        th = self.xp[:, 2]
        px, py = self.xp[:, 0] + L * np.cos(th), self.xp[:, 1] + L * np.sin(th)
        k = envelope_indices(self.ref[:, 0], self.ref[:, 1])
        ax.plot(self.ref[k, 0], self.ref[k, 1], "k--", lw=1.2, label="reference T")
        k = envelope_indices(px, py)
        ax.plot(px[k], py[k], "C0", lw=1.5, label=f"tracked point P (L = {L:g} m)")
        if L > 0:
            k = envelope_indices(self.xp[:, 0], self.xp[:, 1])
            ax.plot(self.xp[k, 0], self.xp[k, 1], "C1", lw=0.8, alpha=0.7,
                    label="axle midpoint M")
        ax.plot(px[0], py[0], "C0o", label="P at t = 0")
        ax.set_xlabel("position x [m]")
        ax.set_ylabel("position y [m]")
        ax.axis("equal")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.set_title(f"{self.name}: trajectory")
        return ax

    def _axes(self, n, title):
        from wmr_symbolic.core.artifacts import new_figure
        fig = new_figure(figsize=(7, 1.8 * n + 0.6), layout="constrained")
        axs = fig.subplots(n, 1, sharex=True, squeeze=False)
        axs = axs[:, 0]
        axs[0].set_title(title)
        axs[-1].set_xlabel("time t [s]")
        for a in axs:
            a.grid(alpha=0.3)
        return fig, axs

    def plot_position_errors(self):
        """Position errors in x, y, θ (world frame) and e_p (Figures 4a/6a).

        The e_p panel shows the convergence band ±:data:`CONVERGENCE_RADIUS`; every panel marks
        the convergence time (``metrics["convergence_time"]``) when the run converged.
        """
        L = self.config["params"]["L"]
        th = self.xp[:, 2]
        ex = self.ref[:, 0] - (self.xp[:, 0] + L * np.cos(th))
        ey = self.ref[:, 1] - (self.xp[:, 1] + L * np.sin(th))
        th_ref = np.unwrap(np.arctan2(self.ref[:, 3], self.ref[:, 2]))
        eth = np.angle(np.exp(1j * (th_ref - th)))
        fig, axs = self._axes(3, f"{self.name}: position tracking errors")
        _line(axs[0], self.t, ex, label="x_T − x_P")
        _line(axs[0], self.t, ey, label="y_T − y_P")
        axs[0].set_ylabel("world-frame error [m]")
        _line(axs[1], self.t, self.x[:, 0], label="e_p1")
        _line(axs[1], self.t, self.x[:, 1], label="e_p2")
        r = CONVERGENCE_RADIUS
        # the band ±r as one line (two segments), across the axis whatever its x-limits
        axs[1].plot([0, 1, np.nan, 0, 1], [r, r, np.nan, -r, -r], color="k", lw=0.6, ls=":",
                    transform=axs[1].get_yaxis_transform(),
                    label=f"±{r:g} m (convergence band)")
        axs[1].set_ylabel("robot-frame error e_p [m]")
        _line(axs[2], self.t, eth, label="θ_T − θ")
        axs[2].set_ylabel("heading error [rad]")
        tc = self.metrics.get("convergence_time")
        for a in axs:
            if tc is not None:
                a.axvline(tc, color="C3", lw=0.8, ls="--", label=f"convergence t = {tc:.3g} s")
            a.legend(fontsize=7, loc="best")
        return fig

    def plot_velocity_errors(self):
        """Linear and angular velocity errors against the reference (Figures 4b/6b)."""
        vx, vy = self.ref[:, 2], self.ref[:, 3]
        ax_, ay_ = self.ref[:, 4], self.ref[:, 5]
        speed_ref = np.hypot(vx, vy)
        omega_ref = (vx * ay_ - vy * ax_) / np.maximum(speed_ref ** 2, 1e-12)
        th = self.xp[:, 2]
        beta = self.pose_rate[:, 0] * np.cos(th) + self.pose_rate[:, 1] * np.sin(th)
        fig, axs = self._axes(2, f"{self.name}: velocity errors")
        _line(axs[0], self.t, speed_ref - beta, label="v_T − β (β: forward speed of M)")
        axs[0].set_ylabel("speed error [m/s]")
        _line(axs[1], self.t, omega_ref - self.pose_rate[:, 2], label="ω_T − ω")
        axs[1].set_ylabel("yaw-rate error [rad/s]")
        for a in axs:
            a.legend(fontsize=8, loc="upper right")
        return fig

    @property
    def weight_labels(self) -> tuple:
        """One label per critic weight (``x1^2``, ``x1*x2``, ...: the monomials of the basis the
        run was configured with, :attr:`config`), in the order of :attr:`W`."""
        from wmr_symbolic.robot.critic import critic_from_mapping
        spec = critic_from_mapping(self.config["controller"]["critic"],
                                   where="config.controller.critic")
        return spec.labels

    def plot_weights(self):
        """Critic weights over time, one line per basis monomial (labels as in the paper; a
        basis of more than :data:`LEGEND_WEIGHTS` functions names its quadratic ones only)."""
        labels = self.weight_labels
        n = self.W.shape[1]
        fig, axs = self._axes(1, f"{self.name}: critic weights Ŵ"
                              + ("" if n <= LEGEND_WEIGHTS else f" ({n} weights)"))
        for i in range(n):
            named = n <= LEGEND_WEIGHTS or _degree(labels[i]) == 2
            _line(axs[0], self.t, self.W[:, i], label=labels[i] if named else "_nolegend_",
                  **({} if named else {"lw": 0.5, "color": "0.6"}))
        axs[0].set_ylabel("weight Ŵ_k [cost/φ_k]")
        if n == 0:     # a controller without a critic (the NMPC's trajectory)
            axs[0].text(0.5, 0.5, "no critic: this controller has no weights",
                        transform=axs[0].transAxes, ha="center", va="center")
            return fig
        axs[0].legend(fontsize=7, ncol=2, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                      title="φ_k" if n <= LEGEND_WEIGHTS else "φ_k (quadratic; others grey)",
                      title_fontsize=7)
        return fig

    def plot_disturbance(self):
        """Observer estimate d̂ against the true lumped disturbance d."""
        fig, axs = self._axes(2, f"{self.name}: disturbance estimate")
        for i in range(2):
            _line(axs[i], self.t, self.d[:, i], "k", lw=1.0, label=f"d_{i + 1} (true)")
            _line(axs[i], self.t, self.d_hat[:, i], "C3--", lw=1.0,
                  label=rf"$\hat d_{i + 1}$ (observer)")
            axs[i].set_ylabel(f"disturbance d_{i + 1} [m/s²]")
            axs[i].legend(fontsize=8, loc="upper right")
        return fig

    def plot_torques(self):
        """Applied wheel torques τ = u_r + u_d over time."""
        fig, axs = self._axes(1, f"{self.name}: wheel torques")
        _line(axs[0], self.t, self.tau[:, 0], label="τ_R")
        _line(axs[0], self.t, self.tau[:, 1], label="τ_L")
        axs[0].set_ylabel("torque τ [N·m]")
        axs[0].legend(fontsize=8, loc="upper right")
        return fig


@dataclass(frozen=True, kw_only=True, eq=False)
class BatchResult:
    """Outcome of :meth:`wmr_symbolic.robot.batch.BatchedClosedLoop.simulate` (one entry per
    run, arrays of length n).

    Attributes
    ----------
    status : numpy.ndarray of str
        ``ok`` or the failure cause (:data:`wmr_symbolic.robot.batch.STATUS`).
    failure_time : numpy.ndarray of float
        Time [s] of the first failure (NaN for ``ok`` runs; never written to a report).
    metrics : dict
        name -> array: ``t_end``, ``convergence_time`` (NaN = never), ``final_error``,
        ``rms_error_after_convergence`` (NaN = never converged), ``max_error_after_convergence``,
        ``running_cost``, ``peak_torque``, ``saturation_time``, ``observer_error_rms`` — as
        :func:`~wmr_symbolic.robot.results.compute_metrics` defines them.
    x0 : numpy.ndarray, shape (n, 4)
        The controller's initial error state.
    z_final : numpy.ndarray, shape (n, nz)
        State at ``t_final``, or for a failed run the state at which it stopped: the sample
        at ``failure_time`` (one after the last valid sample; the last valid state of a
        ``non_finite_state`` run).
    x_final : numpy.ndarray, shape (n, 4)
        The controller's error state at the last valid sample (where ``final_error`` is
        taken; for a finished run the sample before ``t_final``, whose controller output the
        final sample repeats, as ``wmr compare`` scores ``x(T)``): the ``x(T)`` of the
        terminal cost (:func:`~wmr_symbolic.robot.batch_inputs.terminal_cost`).
    t_final : float
        Horizon [s].
    wall_time : float
        Wall-clock time of the integration [s] (not a metric of the runs).
    inputs : dict
        The run inputs (:data:`wmr_symbolic.robot.batch_inputs.RUN_INPUTS`, arrays ``(n, size)``).
    tau_at_failure : numpy.ndarray
        max |τ_i| [N m] at the failing step (0 where none failed that way).
    L : float
        Offset of the tracked point of the controller [m] (for the singular_kappa message).
    """

    status: np.ndarray
    failure_time: np.ndarray
    metrics: dict
    x0: np.ndarray
    z_final: np.ndarray
    x_final: np.ndarray
    t_final: float
    wall_time: float
    inputs: dict
    tau_at_failure: np.ndarray
    L: float

    @property
    def n_runs(self) -> int:
        return int(self.status.size)

    def sweep_status(self) -> np.ndarray:
        """The outcome of every run (:func:`wmr_symbolic.robot.outcome.run_outcome`, the one
        definition of ``ok``): ``ok``, ``not_converged`` or the failure cause."""
        tc = self.metrics["convergence_time"]
        return np.array([run_outcome(str(st), float(t)) for st, t in zip(self.status, tc)],
                        dtype=str)

    def failure_message(self, i: int) -> str | None:
        """The failure of run ``i`` in words (as the sweep's ``error`` column), or None.

        Worded as :func:`~wmr_symbolic.robot.results.check_failures` words its failures.
        """
        st = str(self.status[i])
        m = {k: float(v[i]) for k, v in self.metrics.items()}
        if st == "ok":
            if not np.isfinite(m["convergence_time"]):
                return (f"|e_p| = {m['final_error']:.3g} m at t = {m['t_end']:g} s: did not "
                        f"settle below {CONVERGENCE_RADIUS:g} m")
            return None
        why = {"non_finite_state": "the closed-loop state or controller output turned non-finite",
               "singular_kappa": f"|e_p1 + L| < kappa_margin = "
                                 f"{float(self.inputs['kappa_margin'][i, 0]):g} m "
                                 f"(det kappa near 0; L = {self.L:g} m)",
               "torque_bound": f"|tau| = {float(self.tau_at_failure[i]):.4g} N m exceeds "
                               f"torque_bound = {float(self.inputs['torque_bound'][i, 0]):g} N m"}[st]
        return f"{st}: {why}, at t = {float(self.failure_time[i]):.6g} s"


def reached_metrics(metrics: dict) -> dict:
    """The metrics a report shows: for a stopped run, None for what it did not reach.

    A run that stopped early (``status`` not ``"ok"``) never reached ``t_final``: its
    convergence time, final error, cost and the other :data:`UNREACHED_WHEN_STOPPED`
    quantities describe only its valid samples, so the reports show "—" for them
    (``metrics.json`` keeps their values over the valid samples).

    Parameters
    ----------
    metrics : dict
        :data:`METRIC_KEYS` of one run.

    Returns
    -------
    dict
        A copy, with None for the unreached quantities of a stopped run.
    """
    if metrics["status"] == "ok":
        return dict(metrics)
    return {k: (None if k in UNREACHED_WHEN_STOPPED else v) for k, v in metrics.items()}


def _rms(a):
    return float(np.sqrt(np.mean(a ** 2))) if a.size else None


def compute_metrics(res: dict, *, status, failure, wall_time, method, dt,
                    torque_bound) -> dict:
    """Metrics of :data:`METRIC_KEYS` from the arrays of a run (all finite by construction).

    ``res`` holds the K valid samples (``t``, ``x``, ``tau``: the applied torque, ...);
    ``torque_bound`` [N m] is the actuator's bound (``controller.torque_bound``), for
    ``saturation_time``: the steps between the valid samples, ``0 .. K - 2``, that start
    saturated (:func:`~wmr_symbolic.robot.plant.saturated`), times ``dt``.
    """
    t = res["t"]
    err = np.hypot(res["x"][:, 0], res["x"][:, 1])
    outside = np.flatnonzero(err >= CONVERGENCE_RADIUS)
    if outside.size == 0:
        tc = 0.0
    elif outside[-1] + 1 < t.size and status == "ok":
        tc = float(t[outside[-1] + 1])
    else:
        tc = None
    after = err[t >= tc] if tc is not None else np.array([])
    obs_err = np.linalg.norm(res["d_hat"] - res["d"], axis=1)
    last = t >= t[-1] - 10.0
    sim_time = float(t[-1])
    return {
        "status": status,
        "outcome": run_outcome(status, tc),
        "failure": None if failure is None else str(failure),
        "t_end": sim_time,
        "convergence_time": tc,
        "final_error": float(err[-1]),
        "rms_error_after_convergence": _rms(after),
        "max_error_after_convergence": float(after.max()) if after.size else None,
        "running_cost": float(res["J"][-1]),
        "peak_torque": float(np.abs(res["tau"]).max()),
        "saturation_time": float(dt * np.count_nonzero(saturated(res["tau"][:-1].T,
                                                                 torque_bound))),
        "observer_error_rms": _rms(obs_err),
        "observer_error_rms_last_10s": _rms(obs_err[last]),
        "final_weights": [float(w) for w in res["W"][-1]],
        "wall_time": float(wall_time),
        "realtime_factor": float(sim_time / wall_time) if wall_time > 0 else None,
        "method": method,
        "dt": dt,
    }


def check_failures(*, t, Z, MON, config):
    """Find the first failure in a simulated trajectory.

    Parameters
    ----------
    t : numpy.ndarray, shape (K,)
        Sample times [s].
    Z : numpy.ndarray, shape (nz, K)
        Closed-loop states ``z = (xp, W, eta, J)``, one column per sample
        (:func:`~wmr_symbolic.robot.plant.state_layout`; only ``xp`` is read by position).
    MON : numpy.ndarray, shape (12, K - 1) or (12, K)
        Controller monitor ``(tau, u_r, x, d_hat, det_kappa, omega)`` per step.
    config : wmr_symbolic.robot.scenarios.ScenarioConfig
        The scenario (``params.L``, ``controller.kappa_margin``, and with
        ``controller.actuator = "stop"`` ``controller.torque_bound``: a saturating actuator
        never stops a run).

    Returns
    -------
    (int, NumericalFailure or None)
        The number of valid samples and the failure (cause ``non_finite_state``,
        ``singular_kappa`` or ``torque_bound``) naming the time, state and cause.
    """
    K = Z.shape[1]
    L = config.params.L
    c = config.controller
    finite = np.all(np.isfinite(Z), axis=0)
    mon_finite = np.r_[np.all(np.isfinite(MON), axis=0), True]
    e_p1 = np.r_[MON[MONITOR_BLOCKS["x"].start, :], np.nan]
    tau = (np.r_[np.abs(MON[MONITOR_BLOCKS["tau"], :]).max(axis=0), 0.0] if MON.size
           else np.zeros(K))
    events = []
    bad = np.flatnonzero(~(finite & mon_finite))
    if bad.size:
        events.append((bad[0], "non_finite_state", "the closed-loop state or controller output "
                       "turned non-finite"))
    sing = np.flatnonzero(np.abs(e_p1[:K - 1] + L) < c.kappa_margin)
    if sing.size:
        events.append((sing[0], "singular_kappa", f"|e_p1 + L| < kappa_margin = {c.kappa_margin:g} m "
                       f"(det kappa near 0; L = {L:g} m)"))
    over = (np.flatnonzero(tau[:K - 1] > c.torque_bound) if c.actuator == "stop"
            else np.zeros(0, dtype=int))
    if over.size:
        events.append((over[0], "torque_bound", f"|tau| = {tau[over[0]]:.4g} N m exceeds "
                       f"torque_bound = {c.torque_bound:g} N m"))
    if not events:
        return K, None
    k, cause, why = min(events, key=lambda e: e[0])
    k_valid = max(int(k), 1)
    state = Z[XP, max(k_valid - 1, 0)]
    where = "plant" if cause == "non_finite_state" else "controller"
    return k_valid, NumericalFailure(cause, why, time=float(t[k]), where=where,
                                     state=state if np.all(np.isfinite(state)) else None)
