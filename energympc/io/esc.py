"""ESC command columns: PWM pulses [us] or DShot values, and which of the two a column holds."""

from __future__ import annotations

import numpy as np

from ..errors import InputError

DSHOT_MIN, DSHOT_MAX = 48, 2047  # DShot throttle values; 1-47 are special commands, 0 = stop
PWM_FLOOR_US = 800.0  # no PWM ESC is driven below this: lower values are not pulses


def dshot_to_throttle(v: np.ndarray, src, col: str) -> tuple[np.ndarray, int]:
    """DShot value -> throttle in [0, 1]; returns also the number of stop/command values."""
    v = np.asarray(v, float)
    bad = (v < 0) | (v > DSHOT_MAX) | (np.abs(v - np.round(v)) > 1e-6)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{src}: column '{col}' row {i + 1}: {v[i]:g} is not a DShot value (integers "
            f"0-{DSHOT_MAX}); for PWM pulses use --esc-protocol pwm and --esc-range LO HI"
        )
    stop = v < DSHOT_MIN
    thr = np.where(stop, 0.0, (v - DSHOT_MIN) / (DSHOT_MAX - DSHOT_MIN))
    return thr, int(stop.sum())


def esc_protocol_of(values: np.ndarray, unit: str, protocol: str, col: str, warnings) -> str:
    """'pwm' or 'dshot' for an ESC command column (see :mod:`energympc.io.bench`)."""
    if protocol in ("pwm", "dshot"):
        return protocol
    if unit:  # a unit (us) says PWM
        return "pwm"
    v = values[np.isfinite(values)]
    ints = len(v) and np.all(np.abs(v - np.round(v)) < 1e-6)
    if ints and v.min() >= 0 and v.max() <= DSHOT_MAX and v.min() < PWM_FLOOR_US:
        warnings.append(
            f"'{col}' has no unit and values {v.min():g}-{v.max():g}: read as DShot commands "
            f"(0-{DSHOT_MAX}; below {DSHOT_MIN} = stopped); force with --esc-protocol"
        )
        return "dshot"
    warnings.append(
        f"'{col}' has no unit: read as PWM pulses in us (values {v.min():g}-{v.max():g}); "
        "use --esc-protocol dshot if they are DShot commands"
    )
    return "pwm"
