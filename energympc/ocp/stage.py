"""The stage of the OCP: the runtime parameter layout (:class:`ParamLayout`), the tracking error
and cost ``l_nc`` (report eq. 14) and the energy rate of each measure."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..battery import thevenin
from ..errors import InputError
from ..vehicle import model as M
from .config import (
    ENERGY_MEASURES,
    NREF,
    NU,
    NX,
    NMPCConfig,
)


class ParamLayout:
    """Named slices of the runtime parameter vector shared by every solver of one structure."""

    def __init__(self, n_ref: int):
        self.n_ref = n_ref
        sizes = [
            ("h", 1), ("xref", n_ref * NREF), ("Q", 13), ("R", 4), ("mayer", 1), ("u_s", 4),
            ("p", M.NP), ("wind", 3), ("w_track", 1), ("w_energy", 1),
            ("measure", len(ENERGY_MEASURES)), ("track_scale", 1), ("energy_scale", 1),
            ("rho", 1), ("reg", 1),
        ]  # fmt: skip
        self.slices, i = {}, 0
        for name, n in sizes:
            self.slices[name] = slice(i, i + n)
            i += n
        self.size = i

    def pack(self, cfg: NMPCConfig, pv: np.ndarray, x_ref: np.ndarray, h: float) -> np.ndarray:
        """Numeric parameter vector from a config, model parameters ``pv`` and ``x_ref``."""
        if cfg.scales_pending:
            raise InputError(
                f"NMPCConfig: keys {', '.join(cfg.scales_pending)}: None (the first OCP's) is "
                "taken by NMPCController at its first step; expected numbers to pack the "
                "parameters without one"
            )
        x_ref = np.asarray(x_ref, dtype=float)
        if x_ref.shape != (self.n_ref, NREF):
            raise InputError(
                f"reference: expected x_ref of shape ({self.n_ref}, 13), got {x_ref.shape}"
            )
        out = np.empty(self.size)
        s = self.slices
        out[s["h"]] = h
        out[s["xref"]] = x_ref.ravel()  # row-major: node after node
        out[s["Q"]] = cfg.Q
        out[s["R"]] = cfg.R
        out[s["mayer"]] = cfg.mayer_factor
        out[s["u_s"]] = cfg.u_s
        out[s["p"]] = pv
        out[s["wind"]] = cfg.wind_mps
        out[s["w_track"]] = cfg.w_track
        out[s["w_energy"]] = cfg.w_energy
        out[s["measure"]] = [float(cfg.energy_measure == m) for m in ENERGY_MEASURES]
        out[s["track_scale"]] = cfg.track_scale
        out[s["energy_scale"]] = cfg.energy_scale
        out[s["rho"]] = cfg.slack_penalty
        out[s["reg"]] = cfg.hess_reg
        return out

    def sym(self, P):
        """Dict of symbolic pieces of parameter vector ``P`` (SX or MX)."""
        return {k: P[s] for k, s in self.slices.items()}


# --------------------------------------------------------------------------------------------
# Symbolic building blocks
def tracking_error(x, xref):
    """Residual e of eq. 17-19 (13,): velocity, rate, position differences and q_err."""
    q_err = M.quat_mul(xref[M.IQ], M.quat_conj(x[M.IQ])) - ca.vertcat(1, 0, 0, 0)
    return ca.vertcat(xref[0:9] - x[0:9], q_err)


def l_nc(x, xref, Q):
    """Non-control cost e' diag(Q) e (eq. 16 without the input term)."""
    e = tracking_error(x, xref)
    return ca.dot(Q * e, e)


def energy_rate(x, u, p, measure):
    """Energy rate per second in the selected measure (one-hot ``measure`` over
    :data:`ENERGY_MEASURES`: SOC drop [%], charge [mAh], energy at the terminals [Wh], internal
    losses [Wh]), from the model's pack operating point."""
    V, cur, _, _ = M.operating_point(x, u, p)
    soc, v_rc = M.battery_state(x)
    bs = M.battery_symbols(p)
    soc_drop = -thevenin.soc_rate_pct_per_s(cur, bs)  # %/s
    mah = cur / 3.6  # mAh/s
    wh = V * cur / 3600.0  # Wh/s
    loss = thevenin.loss_power_w(soc, v_rc, cur, bs) / 3600.0  # Wh/s
    return measure[0] * soc_drop + measure[1] * mah + measure[2] * wh + measure[3] * loss


def _stage_symbols(layout, nx: int = NX):
    P = ca.SX.sym("P", layout.size)
    s = layout.sym(P)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", NU)
    xref = ca.SX.sym("xref", NREF)
    du = u - s["u_s"]
    l_track = l_nc(x, xref, s["Q"]) + ca.dot(s["R"] * du, du)  # l(x, u) of eq. 16
    rate = energy_rate(x, u, s["p"], s["measure"])
    return P, s, x, u, xref, l_track, rate
