"""The layout of the state and input vectors (report eq. 1-2 plus the pack): sizes, named
slices and indices, and names. :mod:`energympc.vehicle.model` builds on it; the parameter files'
input bounds and the generated C header (``energympc_dims.h``) use the same names."""

from __future__ import annotations

from ..battery.parameters import MAX_RC

NU, NW = 4, 3
NX_BASE = 14  # rigid body (13) + SOC
NX = NX_BASE + MAX_RC  # the plant: full battery state
IV, IW, IP, IQ, ISOC = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 13), 13
IPD = IP.start + 2  # down position p_d [m] (NED: negative above ground)
IVD = IV.start + 2  # down velocity v_d [m/s]
IDR, IDP, IDF, IDFDIFF = range(NU)  # inputs: gimbal roll, gimbal pitch, throttle, differential
IRC = slice(NX_BASE, NX)  # RC voltages (per cell) [V]
STATE_NAMES = (
    "vn_mps", "ve_mps", "vd_mps", "wx_radps", "wy_radps", "wz_radps",
    "pn_m", "pe_m", "pd_m", "qw", "qx", "qy", "qz", "soc_pct",
    *(f"v_rc{i}_v" for i in range(1, MAX_RC + 1)),
)  # fmt: skip
INPUT_NAMES = ("dR", "dP", "dF", "dFdiff")
