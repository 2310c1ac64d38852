"""Synthetic twin of the report's identification bench (2.2) and of the current probe (6.1).

SYNTHETIC DATA, generated from a parameter file: the physics of the bench is the model of
:mod:`energympc.vehicle.model` (``get_model().wrench_bench`` and ``.current_bench``: a stiff
bench supply at ``propulsion.v_ref_v``, where eq. 7-8 and the current curve hold as identified;
``gimbal_angles``); nothing here restates the vehicle equations. What this module adds is the
*bench*, with these documented assumptions (:data:`BENCH`):

- Force/torque sensor sampled at 200 Hz with 0.3 ms timestamp jitter, white noise, extra
  vibration noise proportional to throttle, the Table 1 biases (``sensor_bias``) plus a small
  residual offset that drifted since the no-load recording (removed by the pre-experiment
  offset, report 2.2.1), and the weight m g of the drone hanging on it (+F_D).
- The sensor reports the propulsion wrench in body axes; torques are taken about the sensor
  origin, 0.443 m above the gimbal joint (from the report's ratios T_y/F_N = 0.451 m and
  T_x/-F_E = 0.435 m of eq. 9-10), and T_z is reported as -M_z: eq. 5 applies the measured
  T_z of eq. 8 as -o_F T_z.
- Commands logged at 50 Hz; steps happen at command instants. Each command reaches the
  propulsion after the pure delay ``input_delay_s`` (28 ms, 2.2.7) and a first-order lag
  (propeller spin-up 40 ms, servo 30 ms). The propulsion is disarmed (zero wrench) during the
  rest before the first command.
- Step sequences of the report: thrust dF 0.1 every 3 s to 0.6 and back (2.2.2); diff torque
  dFdiff 0.05 steps to 0.2, to -0.2, back to 0 at dF = 0.5 (2.2.3); vectoring dP then dR in 0.1
  steps to +-0.2 at dF = 0.5 (2.2.4); gimbal photos dR in [0, -1] by -0.1 with 0.05 deg reading
  noise (2.2.5); bifilar pendulum 5 trials of 10 (xx, yy) and 20 (zz) oscillations timed with
  0.1 s stopwatch noise, D = 0.30 m, h = 1.0 m (2.2.6).
- Current probe on the thrust experiment at 50 Hz (6.1), and a Tyto/RCbenchmark-format steps
  test (ESC 1000-2000 us in 50 us steps, 2 s each, 4 samples in the settled second), one of
  them with an ESC power limit at dF = 0.8 so that thrust and current saturate.

Regenerate the shipped files: ``python -m energympc.identification.synthetic identification``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from ..vehicle.model import get_model, gimbal_angles, param_vector
from ..vehicle.parameters import Params, load_params
from .fits import bifilar_period, polyfit

BENCH = {
    "rate_hz": 200.0,
    "jitter_s": 3e-4,
    "cmd_rate_hz": 50.0,
    "sim_rate_hz": 1000.0,
    "noise": {"fn_n": 0.03, "fe_n": 0.03, "fd_n": 0.05, "tx_nm": 1.5e-3, "ty_nm": 1.5e-3,
              "tz_nm": 5e-4},
    "vibration_per_throttle": {"fn_n": 0.10, "fe_n": 0.10, "fd_n": 0.15, "tx_nm": 4e-3,
                               "ty_nm": 4e-3, "tz_nm": 8e-4},
    "residual_offset": {"fn_n": 0.021, "fe_n": -0.034, "fd_n": 0.046, "tx_nm": 1.1e-3,
                        "ty_nm": -0.9e-3, "tz_nm": 0.6e-3},
    "sensor_to_gimbal_m": 0.443,
    "motor_tau_s": 0.040,
    "servo_tau_s": 0.030,
    "rest_s": 3.0,
    "step_s": 3.0,
    "no_load_s": 5.0,
    "photo_noise_deg": 0.05,
    "pendulum": {"d_m": 0.30, "h_m": 1.0, "trials": 5, "oscillations": {"xx": 10, "yy": 10,
                                                                          "zz": 20},
                 "stopwatch_noise_s": 0.1},
    "current_noise_a": 0.05,
    "voltage_noise_v": 0.01,
    "power_rate_hz": 50.0,
    "tyto": {"esc_step_us": 50, "hold_s": 2.0, "samples": 4, "saturation_throttle": 0.8},
}  # fmt: skip

WRENCH = ("fn_n", "fe_n", "fd_n", "tx_nm", "ty_nm", "tz_nm")
BIAS_KEY = {c: c for c in WRENCH}


# --------------------------------------------------------------------------------------------
def thrust_levels():
    up = np.round(np.arange(0.1, 0.61, 0.1), 3)
    return list(up) + list(up[-2::-1]) + [0.0]


def diff_levels():
    a = [0.05, 0.10, 0.15, 0.20, 0.15, 0.10, 0.05, 0.0]
    return a + [-v for v in a[:-1]] + [0.0]


def vectoring_levels():
    return [0.1, 0.2, 0.1, 0.0, -0.1, -0.2, -0.1, 0.0]


def schedule_thrust():
    """Input vectors [dR, dP, dF, dFdiff] of the thrust experiment, one per step (each held
    ``BENCH['step_s']``, :meth:`Bench.commands`)."""
    return [[0.0, 0.0, v, 0.0] for v in thrust_levels()]


def schedule_diff(dF=0.5):
    return [[0.0, 0.0, dF, 0.0]] + [[0.0, 0.0, dF, v] for v in diff_levels()]


def schedule_vectoring(dF=0.5):
    rows = [[0.0, 0.0, dF, 0.0]]
    rows += [[0.0, v, dF, 0.0] for v in vectoring_levels()]
    rows += [[v, 0.0, dF, 0.0] for v in vectoring_levels()]
    return rows


class Bench:
    """The bench: command schedule -> logged commands and sensor streams (SI, canonical names)."""

    def __init__(self, params: Params | None = None, bench: dict | None = None, seed: int = 0):
        self.params = params or load_params()
        self.pv = param_vector(self.params)
        self.b = {**BENCH, **(bench or {})}
        self.rng = np.random.default_rng(seed)
        self.model = get_model()

    # -- time histories ------------------------------------------------------------------------
    def commands(self, steps: list[list[float]]):
        """Command log at ``cmd_rate_hz``: rest (zeros) then each step for ``step_s``."""
        b = self.b
        t_end = b["rest_s"] + len(steps) * b["step_s"] + 1.0
        t = np.arange(0.0, t_end, 1.0 / b["cmd_rate_hz"])
        u = np.zeros((len(t), 4))
        k = np.floor((t - b["rest_s"]) / b["step_s"] + 1e-9).astype(int)
        on = t >= b["rest_s"] - 1e-9
        idx = np.clip(k, 0, len(steps) - 1)
        u[on] = np.asarray(steps, float)[idx[on]]
        return t, u

    def effective_inputs(self, t_cmd, u_cmd):
        """Fine grid of what the propulsion and servos do: delay, then first-order lag."""
        b = self.b
        dt = 1.0 / b["sim_rate_hz"]
        t = np.arange(0.0, t_cmd[-1], dt)
        delay = self.params.input_delay_s
        idx = np.searchsorted(t_cmd, t - delay + 1e-9, side="right") - 1
        u_del = np.where(idx[:, None] >= 0, u_cmd[np.clip(idx, 0, None)], 0.0)
        taus = np.array([b["servo_tau_s"], b["servo_tau_s"], b["motor_tau_s"], b["motor_tau_s"]])
        alpha = 1.0 - np.exp(-dt / taus)
        x = np.empty_like(u_del)
        for j in range(4):  # exact discretisation of the lag for an input held over dt
            x[:, j] = lfilter([0.0, alpha[j]], [1.0, alpha[j] - 1.0], u_del[:, j])
        armed = t >= b["rest_s"] + delay
        return t, x, armed

    def wrench_at_sensor(self, u_eff, armed):
        """Propulsion wrench as the sensor reports it (module docstring), (n, 6)."""
        F, M = self.model.wrench_bench.map(u_eff.shape[0])(u_eff.T, self.pv)
        F, M = np.array(F).T, np.array(M).T
        s = self.b["sensor_to_gimbal_m"] - self.params.data["gimbal_to_com_m"]
        # transport the moment from the CoM to the sensor origin (s above the CoM, body z down)
        tx = M[:, 0] - s * F[:, 1]
        ty = M[:, 1] + s * F[:, 0]
        tz = -M[:, 2]  # eq. 5 applies the measured T_z (eq. 8) as -o_F T_z
        w = np.column_stack([F, tx, ty, tz])
        w[~armed] = 0.0
        return w

    def sensor_log(self, t_fine, wrench, throttle, channels, *, loaded=True):
        """Sample at 200 Hz with jitter; add noise, vibration, weight, Table 1 bias, drift."""
        b = self.b
        n = int(t_fine[-1] * b["rate_hz"])
        ts = np.arange(n) / b["rate_hz"] + self.rng.normal(0.0, b["jitter_s"], n)
        ts = np.sort(np.clip(ts, 0.0, t_fine[-1]))
        bias = self.params.data["sensor_bias"]
        cols = {"t_s": ts}
        thr = np.interp(ts, t_fine, throttle)
        for j, c in enumerate(WRENCH):
            if c not in channels:
                continue
            y = np.interp(ts, t_fine, wrench[:, j]) if loaded else np.zeros(n)
            y = y + bias[BIAS_KEY[c]] + self.rng.normal(0.0, b["noise"][c], n)
            if loaded:
                y = y + b["residual_offset"][c]
                y = y + self.rng.normal(0.0, 1.0, n) * b["vibration_per_throttle"][c] * thr
                if c == "fd_n":
                    y = y + self.params.mass_kg * self.params.gravity_mps2
            cols[c] = y
        return pd.DataFrame(cols)

    def power_log(self, t_fine, u_eff):
        """Current probe (6.1) on a stiff bench supply at the model's V_ref (the voltage at which
        eq. 7-8 and battery.current_a hold): bench current and supply voltage."""
        b = self.b
        n = len(t_fine)
        cur = np.array(self.model.current_bench.map(n)(u_eff.T, self.pv)).ravel()
        volt = np.full(n, self.params.propulsion["v_ref_v"])
        tp = np.arange(0.0, t_fine[-1], 1.0 / b["power_rate_hz"])
        return pd.DataFrame(
            {
                "t_s": tp,
                "current_a": np.interp(tp, t_fine, cur)
                + self.rng.normal(0, b["current_noise_a"], len(tp)),
                "voltage_v": np.interp(tp, t_fine, volt)
                + self.rng.normal(0, b["voltage_noise_v"], len(tp)),
            }
        )

    def run(self, steps, channels, *, power=False):
        t_cmd, u_cmd = self.commands(steps)
        t, u_eff, armed = self.effective_inputs(t_cmd, u_cmd)
        w = self.wrench_at_sensor(u_eff, armed)
        cmd = pd.DataFrame(u_cmd, columns=["dR", "dP", "dF", "dFdiff"])
        cmd.insert(0, "t_s", t_cmd)
        out = {"cmd": cmd, "ft": self.sensor_log(t, w, u_eff[:, 2], channels)}
        if power:
            out["power"] = self.power_log(t, u_eff)
        return out

    # -- experiments ---------------------------------------------------------------------------
    def no_load(self):
        n = int(self.b["no_load_s"] * self.b["rate_hz"])
        t = np.arange(n + 1) / self.b["rate_hz"]
        return self.sensor_log(t, np.zeros((n + 1, 6)), np.zeros(n + 1), WRENCH, loaded=False)

    def thrust(self):
        return self.run(schedule_thrust(), ("fd_n",), power=True)

    def diff_torque(self):
        return self.run(schedule_diff(), ("fd_n", "tz_nm"))

    def vectoring(self):
        return self.run(schedule_vectoring(), ("fn_n", "fe_n", "fd_n", "tx_nm",
                                                              "ty_nm"))  # fmt: skip

    def gimbal_photos(self):
        dR = np.round(np.arange(0.0, -1.01, -0.1), 3)
        tx, _ = gimbal_angles(dR, np.zeros_like(dR), self.pv)
        deg = np.degrees(np.asarray(tx, float)) + self.rng.normal(
            0, self.b["photo_noise_deg"], len(dR)
        )
        return pd.DataFrame({"dR": dR, "theta_x_deg": np.round(deg, 2)})

    def pendulum(self):
        pb = self.b["pendulum"]
        J = self.params.data["inertia_kgm2"]
        rows = []
        for axis in ("xx", "yy", "zz"):
            T = bifilar_period(
                self.params.mass_kg, self.params.gravity_mps2, pb["d_m"], pb["h_m"], J[axis]
            )
            n_osc = pb["oscillations"][axis]
            for trial in range(1, pb["trials"] + 1):
                total = n_osc * T + self.rng.normal(0, pb["stopwatch_noise_s"])
                rows.append([axis, trial, n_osc, round(float(total), 2)])
        return pd.DataFrame(rows, columns=["axis", "trial", "oscillations", "total_time_s"])

    def tyto_steps(self, *, saturate: bool = False):
        """A Tyto/RCbenchmark 'steps test' of the coaxial pair on a thrust stand, as exported."""
        ty = self.b["tyto"]
        esc = np.arange(1000, 2001, ty["esc_step_us"])
        rows = []
        t_now = 0.0
        for pulse in esc:
            dF = (pulse - 1000) / 1000.0
            if saturate:  # ESC power limit: output throttle saturates smoothly at the limit
                lim, k = ty["saturation_throttle"], 30.0
                dF_eff = float(min(dF, -np.logaddexp(-k * dF, -k * lim) / k))  # soft minimum
            else:
                dF_eff = dF
            u = np.array([0.0, 0.0, dF_eff, 0.0])
            F, M = self.model.wrench_bench(u, self.pv)
            thrust = -float(F[2])
            torque = -float(M[2])
            cur = float(self.model.current_bench(u, self.pv))
            volt = self.params.propulsion["v_ref_v"]
            for k in range(ty["samples"]):
                t = t_now + ty["hold_s"] - 1.0 + k / ty["samples"]
                c = cur + self.rng.normal(0, self.b["current_noise_a"])
                v = volt + self.rng.normal(0, self.b["voltage_noise_v"])
                th = thrust + self.rng.normal(0, 0.05)
                rows.append((t, int(pulse), torque + self.rng.normal(0, 1e-3), th, v, c))
            t_now += ty["hold_s"]
        return rows


# --------------------------------------------------------------------------------------------
TYTO_HEADER = (
    "Time (s),ESC signal (µs),Servo 1 (µs),Servo 2 (µs),Servo 3 (µs),AccX (g),AccY (g),AccZ (g),"
    "Torque (N·m),Thrust (gf),Voltage (V),Current (A),Motor Electrical Speed (RPM),"
    "Motor Optical Speed (RPM),Electrical Power (W),Mechanical Power (W),Motor Efficiency (%),"
    "Propeller Mech. Efficiency (gf/W),Overall Efficiency (gf/W),Vibration (g),App message,"
)


def tyto_csv(rows, rng) -> str:
    """Rows (t, esc, torque, thrust_n, V, I) in the RCbenchmark export layout (trailing commas,
    empty servo cells, zero RPM/mechanical columns when no RPM probe is fitted)."""
    lines = [TYTO_HEADER]
    for t, esc, tq, th, v, c in rows:
        gf = th / 9.80665e-3
        p = v * c
        acc = rng.normal([0.0, 0.0, -1.0], 0.01)
        eff = gf / p if p > 0 else 0.0
        lines.append(
            f"{t:.4f},{esc},,,,{acc[0]:.4f},{acc[1]:.4f},{acc[2]:.4f},{tq:.5f},{gf:.2f},"
            f"{v:.4f},{c:.4f},0,0,{p:.3f},0,0,0,{eff:.4f},{abs(rng.normal(0, 0.05)):.4f},,"
        )
    return "\n".join(lines) + "\n"


def vectoring_truth(params: Params | None = None, dF: float = 0.5) -> dict:
    """Eq. 9-10 coefficients the model implies at the bench (noise-free steady state, same
    sensor transform and step levels): the twin's ground truth for the vectoring fit."""
    bench = Bench(params)
    lv = np.array(sorted(set(vectoring_levels()) | {0.0}))
    out = {}
    for axis, col in (("dP", 1), ("dR", 0)):
        u = np.zeros((len(lv), 4))
        u[:, 2] = dF
        u[:, col] = lv
        w = bench.wrench_at_sensor(u, np.ones(len(lv), bool))
        if axis == "dP":
            out["fn_dp_n"] = polyfit(lv, w[:, 0], 1).coef
            out["ty_dp_nm"] = polyfit(lv, w[:, 4], 1).coef
        else:
            out["fe_dr_n"] = polyfit(lv, w[:, 1], 1).coef
            out["tx_dr_nm"] = polyfit(lv, w[:, 3], 1).coef
    return {k: {"c1": float(v[0]), "c0": float(v[1])} for k, v in out.items()}


# --------------------------------------------------------------------------------------------
BANNER = (
    "# SYNTHETIC DATA - not a measurement. Generated by `python -m "
    "energympc.identification.synthetic` from {params} (seed {seed}); bench assumptions in "
    "energympc/identification/synthetic.py (BENCH).\n"
)


def _yaml(text: str, params: str, seed: int) -> str:
    return BANNER.format(params=params, seed=seed) + text


def experiment_yamls() -> dict[str, str]:
    """Experiment descriptions for the shipped files (paths relative to experiments/)."""
    cmd = "columns: [t_s, dR, dP, dF, dFdiff]"
    nl = "no_load: {file: ../bench/no_load_ft.csv.gz, columns: [t_s, fn_n, fe_n, fd_n, tx_nm, ty_nm, tz_nm]}"  # noqa: E501
    return {
        "bias": """kind: bias                 # report 2.2.1, Table 1 (sensor without the drone)
recordings:
  - {file: ../bench/no_load_ft.csv.gz, columns: [t_s, fn_n, fe_n, fd_n, tx_nm, ty_nm, tz_nm]}
""",
        "thrust": f"""kind: thrust               # report 2.2.2, eq. 7
recordings:
  - {{file: ../bench/thrust_cmd.csv.gz, {cmd}}}
  - {{file: ../bench/thrust_ft.csv.gz, columns: [t_s, fd_n]}}
{nl}
settle_s: 1.0
""",
        "delay": f"""kind: delay                # report 2.2.7 (thrust experiment, throttle drops)
recordings:
  - {{file: ../bench/thrust_cmd.csv.gz, {cmd}}}
  - {{file: ../bench/thrust_ft.csv.gz, columns: [t_s, fd_n]}}
{nl}
direction: down
""",
        "diff_torque": f"""kind: diff_torque          # report 2.2.3, eq. 8
recordings:
  - {{file: ../bench/diff_torque_cmd.csv.gz, {cmd}}}
  - {{file: ../bench/diff_torque_ft.csv.gz, columns: [t_s, fd_n, tz_nm]}}
{nl}
settle_s: 1.0
""",
        "vectoring": f"""kind: vectoring            # report 2.2.4, eq. 9-10
recordings:
  - {{file: ../bench/vectoring_cmd.csv.gz, {cmd}}}
  - {{file: ../bench/vectoring_ft.csv.gz, columns: [t_s, fn_n, fe_n, fd_n, tx_nm, ty_nm]}}
{nl}
settle_s: 1.0
""",
        "gimbal": """kind: gimbal               # report 2.2.5, eq. 12 (angles read on photos)
method: photos
recordings:
  - {file: ../bench/gimbal_photos.csv, columns: [dR, theta_x_deg]}
symmetric: true            # the report measured one axis; y takes the same line
""",
        "gimbal_forces": f"""kind: gimbal               # report 2.2.5, eq. 11 -> 12 (back-calculated from forces)
method: forces
recordings:
  - {{file: ../bench/vectoring_cmd.csv.gz, {cmd}}}
  - {{file: ../bench/vectoring_ft.csv.gz, columns: [t_s, fn_n, fe_n, fd_n, tx_nm, ty_nm]}}
{nl}
symmetric: false           # both axes are measured here (dR sweep -> x, dP sweep -> y)
""",  # noqa: E501
        "inertia": """kind: inertia              # report 2.2.6, eq. 13 (bifilar pendulum)
recordings:
  - {file: ../bench/pendulum.csv, columns: [axis, trial, oscillations, total_time_s]}
string_spacing_m: 0.30     # D
string_length_m: 1.0       # h
""",
        "current_probe": """kind: current              # report 6.1: probe on the thrust test
recordings:
  - {file: ../bench/thrust_cmd.csv.gz, columns: [t_s, dR, dP, dF, dFdiff]}
  - {file: ../bench/thrust_power.csv.gz, columns: [t_s, current_a, voltage_v]}
settle_s: 0.5
""",
    }


def _round(df: pd.DataFrame, digits: dict) -> pd.DataFrame:
    out = df.copy()
    for c in out.columns:
        out[c] = out[c].round(digits.get(c, digits.get("*", 4)))
    return out


# Quantisation well below the noise (0.01 N vs 0.03-0.05 N, 1e-3 N m vs 1.5e-3 N m, 1e-4 vs
# 5e-4 N m) keeps the files small without biasing the plateau means.
DIGITS = {"t_s": 4, "fn_n": 2, "fe_n": 2, "fd_n": 2, "tx_nm": 3, "ty_nm": 3, "tz_nm": 4,
          "current_a": 3, "voltage_v": 3, "dR": 3, "dP": 3, "dF": 3, "dFdiff": 3}  # fmt: skip


def generate(params_path: str | None = None, seed: int = 0) -> dict[str, pd.DataFrame | str]:
    """All datasets in memory: file name (relative to identification/bench) -> DataFrame/text."""
    params = load_params(params_path)
    bench = Bench(params, seed=seed)
    files: dict[str, pd.DataFrame | str] = {"no_load_ft.csv.gz": bench.no_load()}
    for name, fn in (("thrust", bench.thrust), ("diff_torque", bench.diff_torque),
                     ("vectoring", bench.vectoring)):  # fmt: skip
        for stream, df in fn().items():
            files[f"{name}_{stream}.csv.gz"] = df
    files["gimbal_photos.csv"] = bench.gimbal_photos()
    files["pendulum.csv"] = bench.pendulum()
    files["current_tyto.csv"] = tyto_csv(bench.tyto_steps(), bench.rng)
    files["current_tyto_saturated.csv"] = tyto_csv(bench.tyto_steps(saturate=True), bench.rng)
    return files


def write(out_dir: str | Path, params_path: str | None = None, seed: int = 0) -> list[Path]:
    """Write bench/*.csv(.gz) and experiments/*.yaml under ``out_dir`` (atomically)."""
    import gzip

    from ..io.atomic import atomic_path, write_text

    out = Path(out_dir)
    src = params_path or "energympc/data/tvc2.yaml"
    written = []
    for name, obj in generate(params_path, seed).items():
        path = out / "bench" / name
        if isinstance(obj, str):
            written.append(write_text(path, obj))
            continue
        text = _round(obj, DIGITS).to_csv(index=False, lineterminator="\n")
        with atomic_path(path) as tmp:
            if name.endswith(".gz"):
                # mtime=0: the same inputs give byte-identical files (reviewable diffs)
                tmp.write_bytes(gzip.compress(text.encode(), mtime=0))
            else:
                tmp.write_text(text, encoding="utf-8")
        written.append(path)
    for name, text in experiment_yamls().items():
        written.append(write_text(out / "experiments" / f"{name}.yaml", _yaml(text, src, seed)))
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m energympc.identification.synthetic",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("out_dir", help="folder to write bench/ and experiments/ into")
    ap.add_argument("--params", default=None, help="parameter file (default: shipped tvc2.yaml)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for p in write(args.out_dir, args.params, args.seed):
        print(f"{p}  {p.stat().st_size / 1024:.1f} KiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
