"""Battery prior: a current-vs-throttle curve from momentum theory (report 6.1).

The report never measured the pack current. Until a bench fit replaces it (``energympc
fit-current``), the shipped ``tvc2.yaml`` carries a *synthetic default* derived here from
documented assumptions, so that the SOC state of the model (report eq. 20) has a plausible driver:

    P_ideal = T^{3/2} / sqrt(2 rho A)                     (ideal hover power, one actuator disc)
    P_shaft = kappa_coax * P_ideal / FM                   (coaxial interference, figure of merit)
    I(dF)   = I_avionics + P_shaft(T(dF)) / (eta * V_pack)

with T(dF) the identified thrust polynomial (eq. 7). The curve is then fitted by a cubic
polynomial in dF so that the OCP sees a smooth, cheap expression.
"""

from __future__ import annotations

import numpy as np

from .model import NP, PI, thrust_magnitude


def thrust_magnitude_n(dF, c2: float, c1: float, c0: float):
    """Thrust magnitude T [N] of eq. 7 for coefficients c2, c1, c0 (the model's own map)."""
    p = np.zeros(NP)
    p[[PI["thrust_c2"], PI["thrust_c1"], PI["thrust_c0"]]] = c2, c1, c0
    return thrust_magnitude(np.asarray(dF, dtype=float), p)


def momentum_theory_current_a(dF, thrust_coeffs: dict, pack_voltage_v: float, prior: dict):
    """Pack current [A] at throttle ``dF`` from momentum theory (see module docstring).

    ``prior`` is the file's ``battery.prior``: rotor_radius_m (propeller radius [m]),
    air_density_kgm3 [kg/m^3], figure_of_merit FM [-], coaxial_factor kappa [-],
    drive_efficiency eta (motor x ESC) [-], avionics_current_a I_avionics [A]."""
    T = np.maximum(thrust_magnitude_n(dF, **thrust_coeffs), 0.0)
    area = np.pi * prior["rotor_radius_m"] ** 2
    p_ideal = T**1.5 / np.sqrt(2.0 * prior["air_density_kgm3"] * area)
    p_shaft = prior["coaxial_factor"] * p_ideal / prior["figure_of_merit"]
    return prior["avionics_current_a"] + p_shaft / (prior["drive_efficiency"] * pack_voltage_v)


def fit_prior_polynomial(thrust_coeffs: dict, pack_voltage_v: float, prior: dict, order: int = 3):
    """Least-squares polynomial (ascending a_0..a_order) of the prior on dF in [0, 1]."""
    dF = np.linspace(0.0, 1.0, 201)
    current = momentum_theory_current_a(dF, thrust_coeffs, pack_voltage_v, prior)
    return np.polynomial.polynomial.polyfit(dF, current, order)
