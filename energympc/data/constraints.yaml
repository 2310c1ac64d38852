# Input and state constraints of the OCP (report eq. 15) and NMPC tuning (report 3.1 / Fig. 13).
bounds:
  dR: [-1.0, 1.0]
  dP: [-1.0, 1.0]
  dF: [0.0, 1.0]
  dFdiff: [-1.0, 1.0]
  z_max_m: 0.0                      # NED: z <= 0 keeps the vehicle above the ground
  # Optional tighter throttle band (report 6 suggests [0.3, 0.7]); null keeps the bounds above.
  throttle_safe: null
nmpc:
  horizon_s: 2.0
  nodes: 25
  # 2 RK4 steps of 40 ms per 80 ms interval: per interval within 3e-5 m/s, 2e-6 m and 1e-5 of
  # a 64-step solution at tumbling states (|omega| ~ 1 rad/s, any input; tests/test_model.py),
  # every manoeuvre's closed-loop metrics equal to 5 digits to 4 steps (2026-12-20), stable for
  # RC time constants above 15 ms; half the linearisation's work of 4 steps
  rk4_substeps: 2
  Q: {v: [1, 1, 1], w: [1, 1, 1], p: [10, 10, 10], q: [10, 10, 10, 10]}
  R: [1, 1, 1, 1]
  mayer_factor: 10.0
  u_s: [0.0, 0.0, 0.5, 0.0]
