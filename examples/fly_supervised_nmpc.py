"""Fly a manoeuvre with the supervised energy-aware NMPC and plot position and current.

The NMPC (embedded real-time SQP) minimises J = (1 - w) J_track / s_t + w J_energy / s_e, the
two terms normalised by the manoeuvre's first OCP (``em.normalised_tuning``); the supervisor runs
the cascaded PID whenever the NMPC is late or unhealthy. The simulator is the 200 Hz plant with
the 28 ms identified input delay, here in a 2 m/s wind.

    python examples/fly_supervised_nmpc.py --out example-output
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from _common import out_dir  # noqa: E402

import energympc as em  # noqa: E402
from energympc.supervisor.build import build_supervised_nmpc  # noqa: E402

out = out_dir(__doc__)
params, constraints = em.load_params(), em.load_constraints()
man = em.get_manoeuvre("relocate_2m")  # 2 m north in 5 s
x0 = man.x0(params)

# the embedded NMPC (solver "embedded", mode "rti") with w = 0.3 on charge, its scales from the
# manoeuvre's first OCP, supervised. Deadline measured on this thread's CPU time: other
# processes sharing the machine (a laptop, CI) do not count against the NMPC; on the flight
# computer use the default "wall"
ctrl = build_supervised_nmpc(params, constraints, man.reference(), x0, w_energy=0.3,
                             measure="charge", config=em.SupervisorConfig(clock="cpu"))  # fmt: skip
res = em.simulate(ctrl, man.reference(), man.duration_s, params, x0=x0,
                  wind=em.Wind(speed_mps=2.0, from_deg=0.0))  # fmt: skip

m = res.metrics
print(f"{man.id}: final error {m['final_position_error_m']:.3f} m, "
      f"tracking rms {m['tracking_rms_m']:.3f} m")  # fmt: skip
print(f"battery: {m['charge_used_mah']:.1f} mAh, {m['energy_used_wh']:.3f} Wh, "
      f"peak {m['peak_current_a']:.1f} A")  # fmt: skip
print(
    f"modes flown: {sorted(set(res.controls['mode']))}, "
    f"fallback events: {len([e for e in ctrl.events() if e['mode'] == 'fallback'])}"
)

df = res.df
fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
for c, ref in (("pn_m", "ref_pn_m"), ("pd_m", "ref_pd_m")):
    a1.plot(df["t_s"], df[c], label=c)
    a1.plot(df["t_s"], df[ref], "--", label=ref)
a1.set(ylabel="position [m, NED]")
a1.legend(fontsize=7)
a2.plot(df["t_s"], df["current_a"])
a2.set(xlabel="t [s]", ylabel="battery current [A]")
fig.tight_layout()
fig.savefig(out / "supervised_nmpc.png", dpi=100)
print(f"wrote {out / 'supervised_nmpc.png'}")
