"""MAP estimate of a Thevenin pack from a log: a prior-mapped OCV, the initial state and the
current-to-voltage delay as parameters, time-weighted robust least squares (issue 9).

Why: a flight log seldom starts fully rested, seldom rests after a load, and a fit on its first
half must extrapolate the OCV below the SOC it saw. Free OCV knots fit the first half and then
extrapolate flat; a prior curve mapped by a few physical parameters keeps the prior's shape (its
knee at low SOC) where the data do not reach.

Model (per cell; the battery package simulates it, this module only builds its parameters):

    OCV(s) = v_ref + a + b (OCV_prior(s) - v_ref) + delta(s)   [V],  v_ref = OCV_prior(50 %)
    SOC(t)   = s0 - 100 q(t) / Q,   q(t) = int_0^t I(tau - d) dtau          (coulomb counting)
    V_RC,i(0) = v_i0                                                     (the log's initial state)

so the SOC axis of the prior is mapped affinely by (s0, Q) and its voltage axis by (a, b); delta
is a piecewise-linear correction on knots every ``KNOT_SOC_PCT`` over the fitted band, held
constant outside it and penalised (size and second difference), so it only bends the curve
where the data ask for it. d is a delay of the voltage channel behind the current channel.

Objective (maximum a posteriori, Gaussian priors, robust data term):

    sum_k rho( w_k e_k^2 / sigma_v^2 ) + sum_j ((theta_j - mu_j) / sigma_j)^2,
    e_k = (V_model - V_measured)_k / n_s,   w_k = dt_k / 1 s  (equal weight per second of log),

rho = soft_l1 (linear beyond ``ROBUST_SCALE`` sigma_v: spikes of a flight log are not Gaussian).
Priors (documented assumptions, not fitted to any log):
- full-charge rest voltage OCV(100 %) ~ N(v_max_cell_v, 0.03 V) (a LiPo charges to 4.15-4.25 V;
  the pack's own v_max_cell_v);
- b ~ logN(0, 0.3); Q ~ logN(Q_nominal, 0.1) (``capacity_sigma``, wider with --fit-capacity);
- s0 ~ N(SOC of the first rest through the prior curve shifted to the full-charge voltage, 15 %);
  a log with no rest: N(its first seconds sag-corrected with the prior R0, 40 %), and the fit
  starts from that and from 25, 50, 75 and 100 % (the lowest first-pass cost goes on);
- v_i0 ~ N(0, 10 mV) when the log starts at rest, else N(R_i I(0) / n_p, R_i I(0) / n_p);
- d ~ N(0, 0.25 s), bounded to +-0.5 s;
- delta_k ~ N(0, 20 mV), second differences ~ N(0, 10 mV).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SIGMA_V = 0.02  # data noise scale per cell [V] (flight logs: ~10-30 mV incl. unmodelled)
ROBUST_SCALE = 2.0  # soft_l1 turns linear beyond this many sigma_v
KNOT_SOC_PCT = 10.0
SIGMA_FULL_V = 0.03
SIGMA_LOG_B = 0.05  # tight: on a narrow band b trades off against the slow RC pair
SIGMA_SOC0_PCT = 15.0
# no rest in the log: the guess is a loaded voltage sag-corrected with the prior R0 only; the RC
# sag of a flying pack (~0.1 V per cell) is ~30 % SOC on a LiPo's flat middle
SIGMA_SOC0_NO_REST_PCT = 40.0
NO_REST_SOC0_STARTS_PCT = (25.0, 50.0, 75.0, 100.0)
SIGMA_VRC_REST_V = 0.01
SIGMA_DELAY_S = 0.25
MAX_DELAY_S = 0.5
SIGMA_DELTA_V = 0.02
SIGMA_CURV_V = 0.01
LOSS = "soft_l1"
TIME_WEIGHTED = True
MIN_BAND_FOR_KNOTS_PCT = 20.0  # a narrower fitted band gets no shape correction
LSQ = {"ftol": 1e-6, "xtol": 1e-6, "max_nfev": 200}


@dataclass
class MapResult:
    params: object  # BatteryParams
    soc0_pct: float
    v_rc0: np.ndarray
    delay_s: float
    x: np.ndarray
    names: list
    sol: object
    knots: np.ndarray
    n_data: int


def _data_loss(n_data: int):
    """rho(z) for ``least_squares``: soft_l1 (scale ROBUST_SCALE) on the first n_data residuals
    (the data), quadratic on the rest (the priors must keep their Gaussian weight)."""
    c2 = ROBUST_SCALE**2

    def rho(z):
        out = np.empty((3, z.size))
        out[0], out[1], out[2] = z, 1.0, 0.0
        if LOSS == "soft_l1":
            zd = z[:n_data] / c2
            t = 1.0 + zd
            out[0, :n_data] = c2 * 2.0 * (np.sqrt(t) - 1.0)
            out[1, :n_data] = t**-0.5
            out[2, :n_data] = -0.5 * t**-1.5 / c2
        return out

    return rho


def rc_starting_point(prior, n_rc: int, r0_init: float, tau_bounds) -> list[tuple]:
    """(R_i [ohm], tau_i [s]) to start the RC pairs of a fit from: the prior pack's time
    constants and R_i / R0 ratios (scaled to ``r0_init``) when it has ``n_rc`` pairs, else the
    middle of the bounds; time constants kept just inside ``tau_bounds``."""
    prior_rc = list(prior.rc) if len(prior.rc) == n_rc else None
    out = []
    for j, (lo_t, hi_t) in enumerate(tau_bounds):
        if prior_rc is not None and prior.r0_ohm > 0:
            r_j, tau_j = prior_rc[j]
            out.append((r0_init * max(r_j, 1e-6) / prior.r0_ohm,
                        min(max(tau_j, lo_t * 1.01), hi_t / 1.01)))  # fmt: skip
        else:
            out.append((0.5 * r0_init, math.sqrt(lo_t * hi_t)))
    return out


def shift_current(t, i, delay_s: float) -> np.ndarray:
    """The current the voltage responds to at t: I(t - d) (linear interpolation, held at the
    ends). d > 0: the voltage channel lags the current channel."""
    if delay_s == 0.0:
        return np.asarray(i, float)
    return np.interp(np.asarray(t) - delay_s, t, i)


def time_weights(t) -> np.ndarray:
    """w_k = dt_k / 1 s (the interval to the next sample; the last takes the median; gaps
    clipped to 5 median intervals so a logging gap does not dominate)."""
    t = np.asarray(t, float)
    dt = np.diff(t)
    med = float(np.median(dt)) if dt.size else 1.0
    w = np.append(dt, med)
    return np.clip(w, 0.0, 5.0 * med)


def fit_map(
    prior,
    t,
    i,
    v,
    *,
    n_series: int,
    n_parallel: int,
    n_rc: int,
    capacity_ah: float,
    capacity_sigma: float,
    soc0_guess: float,
    starts_rested: bool,
    r0_init: float,
    q_total_ah: float,
    tau_bounds,
    r_bounds,
    fit_delay: bool = True,
    t_coarse=None,
    soc0_sigma_pct: float = SIGMA_SOC0_PCT,
    soc0_starts=(),
) -> MapResult:
    """Fit of the module docstring's model to (t, i, v) (pack current [A], pack voltage [V]);
    ``t_coarse`` (t, i, v) of a binned copy: a first pass there finds the basin cheaply.
    ``soc0_starts`` [%]: further initial SOCs to start from (a log with no rest: the guess
    from a loaded voltage can be tens of % off); each gets a first pass, the lowest cost goes
    on. The prior of s0 stays N(``soc0_guess``, ``soc0_sigma_pct``)."""
    from scipy.optimize import least_squares

    t = np.asarray(t, float)
    i = np.asarray(i, float)
    v = np.asarray(v, float)
    q_pack0 = capacity_ah * n_parallel
    first = t_coarse if t_coarse is not None else (t, i, v)
    best = None
    for s_start in (soc0_guess, *soc0_starts):
        knots = _knots(t, i, s_start, q_pack0)
        m = _MapModel(
            prior, n_series, n_parallel, n_rc, fit_delay, knots, s_start, q_pack0,
            capacity_sigma, starts_rested, float(i[0]), soc0_sigma_pct, soc0_guess,
        )  # fmt: skip
        x0, lb, ub = m.start(r0_init, tau_bounds, r_bounds, q_total_ah)

        def opts(n_data, lb=lb, ub=ub):
            return dict(bounds=(lb, ub), method="trf", loss=_data_loss(n_data), f_scale=1.0, **LSQ)

        if t_coarse is None and not soc0_starts:
            cand = (0.0, m, x0, opts)  # one start, no coarse log: straight to the full pass
        else:
            pre = least_squares(m.residuals_on(*first), x0, **{**opts(len(first[0])),
                                                                "max_nfev": 100})  # fmt: skip
            cand = (pre.cost, m, np.clip(pre.x, np.array(lb) + 1e-9, np.array(ub) - 1e-9), opts)
        if best is None or cand[0] < best[0]:
            best = cand
    _, m, x0, opts = best
    sol = least_squares(m.residuals_on(t, i, v), x0, **opts(t.size))
    bp, s0, vrc0, d = m.unpack(sol.x)
    return MapResult(bp, s0, vrc0, d, sol.x, m.names, sol, m.knots, t.size)


def _knots(t, i, soc0_guess: float, q_pack0: float) -> np.ndarray:
    """SOC [%] of the correction knots: every ``KNOT_SOC_PCT`` over the band the fit sees at
    the nominal capacity, none on a band narrower than ``MIN_BAND_FOR_KNOTS_PCT``."""
    q_cum = np.concatenate([[0.0], np.cumsum(i[:-1] * np.diff(t))]) / 3600.0
    soc_nom = soc0_guess - 100.0 * q_cum / q_pack0
    lo, hi = float(np.clip(soc_nom.min(), 0, 100)), float(np.clip(soc_nom.max(), 0, 100))
    n_knots = (
        int(max(0, math.floor((hi - lo) / KNOT_SOC_PCT) + 1))
        if hi - lo >= MIN_BAND_FOR_KNOTS_PCT
        else 0
    )
    return np.linspace(lo, hi, n_knots) if n_knots else np.zeros(0)


@dataclass
class _MapModel:
    """theta of the module docstring: its names, start and bounds, the pack, initial state and
    delay it stands for, and the prior residuals."""

    prior: object  # BatteryParams
    n_series: int
    n_parallel: int
    n_rc: int
    fit_delay: bool
    knots: np.ndarray
    soc0_guess: float
    q_pack0: float
    capacity_sigma: float
    starts_rested: bool
    i0: float  # first current [A]: the RC pairs' prior when the log starts loaded
    soc0_sigma_pct: float = SIGMA_SOC0_PCT  # prior of s0: N(soc0_mean, soc0_sigma_pct)
    soc0_mean: float | None = None  # None: soc0_guess (the start is also the prior mean)

    def __post_init__(self):
        self.soc_tab = np.asarray(self.prior.ocv_soc_pct, float)
        self.v_prior = np.asarray(self.prior.ocv_cell_v, float)
        self.v_ref = float(np.interp(50.0, self.soc_tab, self.v_prior))
        self.names: list[str] = []
        self.ix: dict[str, int] = {}
        # prior of V_RC,i(0): N(0, 10 mV) at rest, else N(R_i I(0) / n_p, R_i I(0) / n_p)
        n_rc = self.n_rc
        self.vrc_mu = np.zeros(n_rc)
        self.vrc_sd = np.full(n_rc, SIGMA_VRC_REST_V)
        if not self.starts_rested:
            prior_rc = list(self.prior.rc) if len(self.prior.rc) == n_rc else [(0.0, 1.0)] * n_rc
            self.vrc_mu = np.array([r * self.i0 / self.n_parallel for r, _ in prior_rc])
            self.vrc_sd = np.maximum(np.abs(self.vrc_mu), 0.02)

    def start(self, r0_init, tau_bounds, r_bounds, q_total_ah):
        """(x0, lb, ub) of theta; fills ``names``."""
        prior, n_rc, q_pack0 = self.prior, self.n_rc, self.q_pack0
        names, x0, lb, ub = self.names, [], [], []

        def add(name, x, lo_, hi_):
            names.append(name)
            x0.append(x)
            lb.append(lo_)
            ub.append(hi_)

        add("log_r0", math.log(r0_init), math.log(r_bounds[0]), math.log(r_bounds[1]))
        starts = rc_starting_point(prior, n_rc, r0_init, tau_bounds)
        for j, ((lo_t, hi_t), (r_s, tau_s)) in enumerate(zip(tau_bounds, starts, strict=True)):
            add(f"log_r{j + 1}", math.log(r_s), math.log(r_bounds[0]), math.log(r_bounds[1]))
            add(f"log_tau{j + 1}", math.log(tau_s), math.log(lo_t), math.log(hi_t))
        v_full_prior = float(np.interp(100.0, self.soc_tab, self.v_prior))
        a0 = prior.v_max_cell_v - v_full_prior  # start on the full-charge prior
        add("a_v", a0, -0.5, 0.5)
        add("log_b", 0.0, math.log(0.3), math.log(3.0))
        add("soc0_pct", float(np.clip(self.soc0_guess, 1.0, 100.0)), 1.0, 100.0)
        q_lo = max(0.3 * q_pack0, 1.02 * q_total_ah)
        add("log_q", math.log(max(q_pack0, 1.01 * q_lo)), math.log(q_lo), math.log(3.0 * q_pack0))
        for j in range(n_rc):
            add(f"v_rc{j + 1}_0", 0.0, -0.3, 0.6)
        if self.fit_delay:
            add("delay_s", 0.0, -MAX_DELAY_S, MAX_DELAY_S)
        for k in range(self.knots.size):
            add(f"delta_{k}", 0.0, -0.3, 0.3)
        self.ix = {n: k for k, n in enumerate(names)}
        return np.clip(np.array(x0), np.array(lb) + 1e-9, np.array(ub) - 1e-9), lb, ub

    def _soc0_mean(self) -> float:
        return self.soc0_guess if self.soc0_mean is None else self.soc0_mean

    def _deltas(self, x):
        return np.array([x[self.ix[f"delta_{k}"]] for k in range(self.knots.size)])

    def unpack(self, x):
        """(BatteryParams, SOC0 [%], V_RC,i(0) [V], delay [s]) of theta ``x``."""
        ix, n_rc, n_knots = self.ix, self.n_rc, self.knots.size
        r0 = math.exp(x[ix["log_r0"]])
        rc = tuple(
            (math.exp(x[ix[f"log_r{j + 1}"]]), math.exp(x[ix[f"log_tau{j + 1}"]]))
            for j in range(n_rc)
        )
        a, b = x[ix["a_v"]], math.exp(x[ix["log_b"]])
        ocv = self.v_ref + a + b * (self.v_prior - self.v_ref)
        if n_knots:
            dl = self._deltas(x)
            ocv = ocv + (np.interp(self.soc_tab, self.knots, dl) if n_knots > 1 else dl[0])
        for k in range(1, ocv.size):  # keep the table invertible
            ocv[k] = max(ocv[k], ocv[k - 1] + 1e-4)
        q = math.exp(x[ix["log_q"]])
        bp = self.prior.replace(
            n_series=int(self.n_series), n_parallel=int(self.n_parallel), capacity_ah=q,
            r0_ohm=r0, rc=rc, ocv_cell_v=ocv,
        )  # fmt: skip
        vrc0 = np.array([x[ix[f"v_rc{j + 1}_0"]] for j in range(n_rc)])
        d = x[ix["delay_s"]] if self.fit_delay else 0.0
        return bp, float(x[ix["soc0_pct"]]), vrc0, float(d)

    def prior_residuals(self, x, bp) -> np.ndarray:
        """(theta_j - mu_j) / sigma_j of the module docstring's priors."""
        ix, n_rc, n_knots = self.ix, self.n_rc, self.knots.size
        out = [
            (float(np.interp(100.0, self.soc_tab, bp.ocv_cell_v)) - self.prior.v_max_cell_v)
            / SIGMA_FULL_V,
            x[ix["log_b"]] / SIGMA_LOG_B,
            (x[ix["soc0_pct"]] - self._soc0_mean()) / self.soc0_sigma_pct,
            (x[ix["log_q"]] - math.log(self.q_pack0)) / self.capacity_sigma,
        ]
        vrc = np.array([x[ix[f"v_rc{j + 1}_0"]] for j in range(n_rc)])
        out += list((vrc - self.vrc_mu) / self.vrc_sd)
        if self.fit_delay:
            out.append(x[ix["delay_s"]] / SIGMA_DELAY_S)
        if n_knots:
            dl = self._deltas(x)
            out += list(dl / SIGMA_DELTA_V)
            if n_knots >= 3:
                out += list(np.diff(dl, 2) / SIGMA_CURV_V)
        return np.array(out)

    def residuals_on(self, t_, i_, v_):
        """theta -> [time-weighted data residuals / sigma_v, prior residuals] on (t, i, v)."""
        from ..battery import simulate_current_profile

        w = time_weights(t_) if TIME_WEIGHTED else np.full(t_.size, np.median(np.diff(t_)))
        sw = np.sqrt(w) / SIGMA_V / self.n_series

        def res(x):
            bp, s0, vrc0, d = self.unpack(x)
            sim = simulate_current_profile(
                bp, t_, shift_current(t_, i_, d), soc0_pct=s0, v_rc0=vrc0
            )
            return np.concatenate(
                [(sim["voltage_v"].to_numpy() - v_) * sw, self.prior_residuals(x, bp)]
            )

        return res


def map_intervals(res: MapResult) -> dict:
    """95 % intervals of the MAP fit's physical parameters (Gauss-Newton at the solution, the
    priors included; optimistic, the residuals of a log are correlated)."""
    out = {}
    sol = res.sol
    try:
        cov = np.linalg.pinv(sol.jac.T @ sol.jac)
    except np.linalg.LinAlgError:
        return out
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    for k, nm in enumerate(res.names):
        w = min(1.96 * sd[k], 50.0)
        if nm.startswith("log_"):
            key = {"log_r0": "r0_ohm", "log_q": "capacity_ah", "log_b": "ocv_scale_b"}.get(nm)
            if key is None:
                j = nm[-1]
                key = f"rc{j}_r_ohm" if nm.startswith("log_r") else f"rc{j}_tau_s"
            out[key] = [math.exp(res.x[k] - w), math.exp(res.x[k] + w)]
        else:
            out[nm] = [float(res.x[k] - w), float(res.x[k] + w)]
    return out


def map_ocv_note(res: MapResult) -> str:
    """How the MAP fit set the OCV (the report's ``ocv_correction``)."""
    knots = res.knots
    return (
        f"prior OCV mapped (a = {res.x[res.names.index('a_v')] * 1e3:+.1f} mV, "
        f"b = {math.exp(res.x[res.names.index('log_b')]):.3f}), initial SOC and capacity "
        "fitted with priors"
        + (
            f", penalised correction on {knots.size} knots ({knots[0]:.0f}-{knots[-1]:.0f} % SOC)"
            if knots.size
            else ""
        )
    )


def map_warnings(res: MapResult) -> list[str]:
    """Convergence and parameters at a bound (the log does not identify them)."""
    out = []
    if not res.sol.success:
        out.append(f"least squares did not converge: {res.sol.message}")
    for k, nm in enumerate(res.names):
        if res.sol.active_mask[k] != 0 and nm.startswith("log_"):
            out.append(f"{nm[4:]} is at its bound: the log does not identify it")
    return out
