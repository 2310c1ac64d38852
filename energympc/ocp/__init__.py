"""The tracking + energy OCP of the NMPC (report eq. 14-19) and its two transcriptions.

Cost (report eq. 14/16 with the hover offset ``u_s`` of 3.1), per node k::

    l_nc(x)  = e' diag(Q) e,  e = [v_ref - v, w_ref - w, p_ref - p, q_ref o conj(q) - (1,0,0,0)]
    l(x, u)  = l_nc(x) + (u - u_s)' diag(R) (u - u_s)
    J_track  = sum_k h l(x_k, u_k) + mayer_factor l_nc(x_N)
    J        = w_track J_track / track_scale + w_energy J_energy / energy_scale
               + rho (s_eps + s_res)

``J_energy = sum_k E_k`` is the energy used over the horizon in the selected measure (SOC drop [%],
charge [mAh], energy at the terminals [Wh] or internal losses [Wh]), ``E_k = h * rate(x_k, u_k)``
(left-point: the pack state moves little over one interval). The epsilon-constraint
``J_energy <= eps`` and the battery reserve ``soc_N >= reserve`` are soft: slacks ``s >= 0`` with an
exact L1 penalty ``rho`` (the embedded QP caps their multipliers at rho, which is the same thing),
so the problem is always feasible and the constraints hold exactly whenever they can.

Constraints (eq. 15): input bounds on every interval, ``z <= z_max`` on nodes 1..N, x_0 = measured.
The dynamics are :func:`energympc.vehicle.model.dynamics` and nothing else.

Everything numeric (weights, bounds, horizon length, references, model parameters, wind, energy
options) is a runtime parameter: only the number of nodes, RK4 substeps, transcription and
collocation degree fix the structure. ``NMPCConfig.tuning`` holds what changes rarely (the report's
update_config_params), the reference is passed per call (update_tuning_params in the report's
naming is the other way round; we follow what the values are, not the names).
"""

from __future__ import annotations

from .config import (
    BIG,
    ENERGY_MEASURES,
    NO_LIMIT,
    NREF,
    NU,
    NX,
    NZ,
    TRANSCRIPTIONS,
    NMPCConfig,
    soft_constraint_bounds,  # fmt: skip
)
from .radau import RadauOCP
from .shooting import MultipleShootingOCP
from .stage import ParamLayout, energy_rate, l_nc, tracking_error

__all__ = ["BIG", "NO_LIMIT", "ENERGY_MEASURES", "NREF", "NU", "NX", "NZ", "TRANSCRIPTIONS",
           "MultipleShootingOCP", "NMPCConfig", "ParamLayout", "RadauOCP", "build_ocp",
           "energy_rate", "l_nc", "soft_constraint_bounds", "tracking_error"]  # fmt: skip


def build_ocp(cfg: NMPCConfig):
    """The transcription object selected by ``cfg.transcription``."""
    return RadauOCP(cfg) if cfg.transcription == "radau" else MultipleShootingOCP(cfg)
