"""Generate the SYNTHETIC reader test files in tests/data/readers/ (none is a measurement).

    PYTHONPATH=. python tests/data/make_reader_cases.py

Assumptions (seed 0, all files):
- Propulsion current of the coaxial pair: I(dF) = the shipped polynomial of
  energympc/data/tvc2.yaml (battery.current_a.a: 0.4 + 5.75 dF + 40.39 dF^2 + 23.39 dF^3 A),
  plus Gaussian noise of 0.05 A.
- Thrust: T(dF) = 30 dF^2 N (a quadratic rotor), reported in gf, noise 0.5 gf.
- Bench supply: 16.8 V source behind 0.05 ohm (V = 16.8 - 0.05 I), noise 5 mV; the
  current-limited case caps the current at 30 A (constant-current mode: the voltage falls to
  what the motor draws 30 A at, here V = 16.8 * (30 / I(dF)) ** 1.5, a steep collapse).
- Pack for discharge tests and flight logs: 4S LiPo, cell OCV linear 4.15 V -> 3.55 V over the
  discharged charge of 2.2 Ah, pack R0 = 0.1 ohm, no RC dynamics (the readers do not care).
- Flight logs: throttle 0.45 + 0.1 sin(2 pi t / 20 s) on four motors (PWM 1000-2000 us), 2 Hz
  battery messages over 300 s; a second battery instance without current (voltage only).
Each CSV/text file starts with a '# SYNTHETIC ...' line; binary logs carry SYNTHETIC in their
name. Column layouts follow the RCbenchmark/Tyto export (header names, trailing comma).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from energympc.io.dataflash import write_dataflash  # noqa: E402
from energympc.io.ulog import write_ulog  # noqa: E402

OUT = Path(__file__).resolve().parent / "readers"
A = [0.4, 5.7476, 40.3886, 23.3858]
TYTO = (
    "Time (s),{esc},Torque (N·m),Thrust (gf),Voltage (V),Current (A),"
    "Motor Electrical Speed (RPM),Electrical Power (W),App message,"
)
ESC_US = "ESC signal (µs)"
NOTE = "# SYNTHETIC (energympc tests/data/make_reader_cases.py): {what}\n"


def current(dF):
    return np.polynomial.polynomial.polyval(dF, A)


def bench_rows(dF, rng, *, t0=0.0, v_of=None, thrust_offset_gf=0.0, i_cap=None):
    """Rows (t, cmd placeholder, torque, thrust_gf, V, I, rpm, P) at commands dF, 0.5 s apart."""
    cur = current(dF) + rng.normal(0, 0.05, len(dF))
    V = 16.8 - 0.05 * cur if v_of is None else v_of(dF, cur)
    if i_cap is not None:
        over = current(dF) > i_cap
        cur = np.where(over, i_cap + rng.normal(0, 0.05, len(dF)), cur)
        V = np.where(over, 16.8 * (i_cap / current(dF)) ** 1.5, V)
    V = V + rng.normal(0, 0.005, len(dF))
    thrust = 30 * dF**2 / 9.80665e-3 + thrust_offset_gf + rng.normal(0, 0.5, len(dF))
    rpm = np.where(dF > 0, 9000 * np.sqrt(dF), 0)
    t = t0 + 0.5 * np.arange(len(dF))
    return t, cur, V, thrust, rpm


def tyto_lines(t, cmd, cur, V, thrust, rpm, cmd_fmt="{:.0f}"):
    out = []
    for k in range(len(t)):
        c = "" if cmd[k] is None else cmd_fmt.format(cmd[k])
        out.append(
            f"{t[k]:.3f},{c},{-0.001 * thrust[k] / 100:.5f},{thrust[k]:.2f},{V[k]:.4f},"
            f"{cur[k]:.4f},{rpm[k]:.0f},{V[k] * cur[k]:.2f},,"
        )
    return out


def steps(lo=0.0, hi=1.0, n=11, reps=3):
    return np.repeat(np.linspace(lo, hi, n), reps)


def write_text(path: Path, text: str, encoding="utf-8"):
    path.write_bytes(text.encode(encoding))


def bench_cases(rng) -> None:
    """Cases 1-4: thrust-stand exports in the RCbenchmark/Tyto layout: blank commands, DShot,
    header-less text, cp1252."""

    # 1. blank command cells before the ESC starts (the GUI logs before the script runs)
    dF = steps()
    t, cur, V, thr, rpm = bench_rows(dF, rng)
    cmd = [None] * 4 + list(1000 + 1000 * dF[4:])
    cur[:4], rpm[:4] = 0.3, 0
    write_text(
        OUT / "SYNTHETIC_blank_commands.csv",
        NOTE.format(what="4 rows with a blank ESC cell before the ESC starts")
        + TYTO.format(esc=ESC_US)
        + "\n"
        + "\n".join(tyto_lines(t, cmd, cur, V, thr, rpm))
        + "\n",
    )

    # 2. DShot commands under 'ESC signal' without a unit
    dF = steps()
    t, cur, V, thr, rpm = bench_rows(dF, rng)
    ds = np.where(dF > 0, np.round(48 + dF * 1999), 0)
    write_text(
        OUT / "SYNTHETIC_dshot.csv",
        NOTE.format(what="DShot values 0-2047 under 'ESC signal' (no unit)")
        + TYTO.format(esc="ESC signal")
        + "\n"
        + "\n".join(tyto_lines(t, list(ds), cur, V, thr, rpm))
        + "\n",
    )

    # 3. header-less whitespace text: time [s], pulse [us], current [mA], voltage [V]
    dF = steps()
    t, cur, V, thr, rpm = bench_rows(dF, rng)
    rows = [
        f"{t[k]:8.3f} {1000 + 1000 * dF[k]:7.1f} {1000 * cur[k]:9.1f} {V[k]:8.4f}"
        for k in range(len(t))
    ]
    write_text(
        OUT / "SYNTHETIC_noheader.txt",
        NOTE.format(what="no header; columns: time s, pulse us, current mA, voltage V")
        + "\n".join(rows)
        + "\n",
    )

    # 4. 'ESC (µs)' header, written in cp1252 (µ = 0xB5, · = 0xB7)
    dF = steps()
    t, cur, V, thr, rpm = bench_rows(dF, rng)
    write_text(
        OUT / "SYNTHETIC_esc_us_cp1252.csv",
        NOTE.format(what="throttle header 'ESC (µs)', cp1252 encoding")
        + TYTO.format(esc="ESC (µs)")
        + "\n"
        + "\n".join(tyto_lines(t, list(1000 + 1000 * dF), cur, V, thr, rpm))
        + "\n",
        encoding="cp1252",
    )


def bench_variants(rng) -> None:
    """Cases 5-8: sweeps, a tare offset, a supply in current limit, a wide ESC range."""
    # 5. three sweeps separated by blank lines, header repeated, time restarting
    blocks = []
    for k in range(3):
        dF = np.linspace(0, 1, 11)
        t, cur, V, thr, rpm = bench_rows(dF, rng)
        head = TYTO.format(esc=ESC_US) + "\n" if k else ""
        blocks.append(head + "\n".join(tyto_lines(t, list(1000 + 1000 * dF), cur, V, thr, rpm)))
    write_text(
        OUT / "SYNTHETIC_sweeps.csv",
        NOTE.format(what="3 sweeps, blank lines between them, time restarts")
        + TYTO.format(esc=ESC_US)
        + "\n"
        + "\n\n".join(blocks)
        + "\n",
    )

    # 6. tare offset: the load cell reads +15 gf at zero command
    dF = np.concatenate([np.zeros(6), steps(0.1, 1.0, 10, 3)])
    t, cur, V, thr, rpm = bench_rows(dF, rng, thrust_offset_gf=15.0)
    write_text(
        OUT / "SYNTHETIC_tare.csv",
        NOTE.format(what="thrust tare offset +15 gf at zero command")
        + TYTO.format(esc=ESC_US)
        + "\n"
        + "\n".join(tyto_lines(t, list(1000 + 1000 * dF), cur, V, thr, rpm))
        + "\n",
    )

    # 7. bench supply in current limit (30 A) above dF ~ 0.75: the voltage collapses
    dF = steps(0.0, 1.0, 21, 2)
    t, cur, V, thr, rpm = bench_rows(dF, rng, i_cap=30.0)
    write_text(
        OUT / "SYNTHETIC_supply_limit.csv",
        NOTE.format(what="bench supply current limit 30 A: voltage collapse")
        + TYTO.format(esc=ESC_US)
        + "\n"
        + "\n".join(tyto_lines(t, list(1000 + 1000 * dF), cur, V, thr, rpm))
        + "\n",
    )

    # 8. pulses 900-2100 us on an ESC calibrated 900-2100 us (beyond the default 1000-2000)
    dF = steps()
    t, cur, V, thr, rpm = bench_rows(dF, rng)
    pulse = 900 + 1200 * dF
    write_text(
        OUT / "SYNTHETIC_wide_pulse.csv",
        NOTE.format(what="pulses 900-2100 us (ESC calibrated 900-2100 us)")
        + TYTO.format(esc=ESC_US)
        + "\n"
        + "\n".join(tyto_lines(t, list(pulse), cur, V, thr, rpm))
        + "\n",
    )


def discharge_case(rng) -> None:
    """Case 9: a battery pulse test on the bench."""
    # 9. battery discharge/pulse test on the bench (time, current, voltage)
    t = np.arange(0.0, 600.0, 1.0)
    i_load = np.where((t // 60) % 2 == 1, 20.0, 2.0)  # 60 s pulses of 20 A, 2 A between
    q_ah = np.cumsum(i_load) / 3600.0
    ocv = 4 * (4.15 - 0.6 * q_ah / 2.2)
    Vb = ocv - 0.1 * i_load + rng.normal(0, 0.003, len(t))
    ib = i_load + rng.normal(0, 0.02, len(t))
    lines = [
        f"{t[k]:.1f},1500,0.0,0.0,{Vb[k]:.4f},{ib[k]:.4f},0,{Vb[k] * ib[k]:.2f},,"
        for k in range(len(t))
    ]
    write_text(
        OUT / "SYNTHETIC_discharge.csv",
        NOTE.format(what="4S pack pulse test: 20 A / 2 A every 60 s, 600 s")
        + TYTO.format(esc=ESC_US)
        + "\n"
        + "\n".join(lines)
        + "\n",
    )


def flight_logs(rng) -> None:
    """PX4 ULog and ArduPilot DataFlash flight logs (binary, text, old firmware, no battery)."""
    tb = np.arange(0.0, 300.0, 0.5)  # battery messages at 2 Hz
    thr_cmd = 0.45 + 0.1 * np.sin(2 * np.pi * tb / 20.0)
    i_fl = current(thr_cmd) + rng.normal(0, 0.05, len(tb))
    mah = np.cumsum(i_fl) * 0.5 / 3.6
    v_fl = 4 * (4.15 - 0.6 * mah / 2200.0) - 0.1 * i_fl + rng.normal(0, 0.003, len(tb))
    pwm = 1000 + 1000 * thr_cmd
    t_us = (1e6 * (tb + 12.0)).astype(np.uint64)  # boot clock: the log starts 12 s after boot

    # PX4 ULog: battery_status instance 0 without current (-1), instance 1 measured; PWM
    # outputs 0-3 are the motors, 4 a constant servo, 5-7 unused (0)
    bat0 = {
        "timestamp": t_us,
        "voltage_v": v_fl + 0.05,
        "voltage_filtered_v": v_fl,
        "current_a": -np.ones(len(tb)),
        "current_filtered_a": -np.ones(len(tb)),
        "discharged_mah": np.zeros(len(tb)),
    }
    bat1 = {
        "timestamp": t_us + 500,
        "voltage_v": v_fl,
        "voltage_filtered_v": v_fl,
        "current_a": i_fl,
        "current_filtered_a": i_fl,
        "discharged_mah": mah,
    }
    outs = {"timestamp": t_us - 1000}
    for k in range(8):
        outs[f"output[{k}]"] = pwm if k < 4 else (np.full(len(tb), 1500.0) if k == 4 else 0 * pwm)
    write_ulog(
        OUT / "SYNTHETIC_flight.ulg",
        {"actuator_outputs": outs, "battery_status": bat0, "battery_status#1": bat1},
    )

    # ArduPilot DataFlash: BAT instance 0 measured, instance 1 voltage only; RCOU C1-C4 motors
    parm = [(0, "MOT_PWM_MIN", 1000.0), (0, "MOT_PWM_MAX", 2000.0)]
    bat_rows, rcou_rows = [], []
    for k in range(len(tb)):
        tu = int(t_us[k])
        bat_rows.append((tu, 0, float(v_fl[k]), float(i_fl[k]), float(mah[k])))
        bat_rows.append((tu + 100, 1, float(v_fl[k] + 0.02), 0.0, 0.0))
        p = int(round(pwm[k]))
        rcou_rows.append((tu - 1000, p, p, p, p, 1500, 0, 0, 0))
    msgs = {
        "PARM": ("QNf", ["TimeUS", "Name", "Value"], parm),
        "BAT": ("QBfff", ["TimeUS", "Inst", "Volt", "Curr", "CurrTot"], bat_rows),
        "RCOU": ("QHHHHHHHH", ["TimeUS"] + [f"C{i}" for i in range(1, 9)], rcou_rows),
    }
    write_dataflash(OUT / "SYNTHETIC_flight.bin", msgs)
    short = {k: (f, c, r if k == "PARM" else r[: len(r) // 5]) for k, (f, c, r) in msgs.items()}
    write_dataflash(OUT / "SYNTHETIC_flight.log", short)  # the first 60 s, as text
    # old firmware (2014): CURR with centivolts/centiamps as int16, RCOU Ch1..Ch8, TimeMS
    curr_rows = [
        (
            int(t_us[k] // 1000),
            int(thr_cmd[k] * 1000),
            int(round(100 * v_fl[k])),
            int(round(100 * i_fl[k])),
            5000,
            float(mah[k]),
        )
        for k in range(len(tb))
    ]
    old_rcou = [
        (int(t_us[k] // 1000) - 1, *([int(round(pwm[k]))] * 4), 1500, 0, 0, 0)
        for k in range(len(tb))
    ]
    write_dataflash(
        OUT / "SYNTHETIC_old_curr.bin",
        {
            "CURR": ("IhhhHf", ["TimeMS", "Throttle", "Volt", "Curr", "Vcc", "CurrTot"], curr_rows),
            "RCOU": ("Ihhhhhhhh", ["TimeMS"] + [f"Ch{i}" for i in range(1, 9)], old_rcou),
        },
    )
    # a log without battery messages
    write_dataflash(OUT / "SYNTHETIC_no_battery.bin", {"RCOU": msgs["RCOU"]})


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)  # one stream, drawn in file order: the files stay the same
    bench_cases(rng)
    bench_variants(rng)
    discharge_case(rng)
    flight_logs(rng)


if __name__ == "__main__":
    main()
    for p in sorted(OUT.iterdir()):
        print(f"{p.stat().st_size:8d}  {p.relative_to(ROOT)}")
