"""Fly the supervised controller in real time at 50 Hz against a vehicle on the DDS link
(energympc/link/fly.py): `energympc sitl` on loopback, or PX4 through its uXRCE-DDS agent, on
the PX4 topics with the px4_msgs (v1.15) types on their ROS 2 names.

The controller is the supervised energy-aware NMPC the studies fly (the NMPC, the supervisor with
its PID fallback, delay compensation and battery limits, and the battery EKF on the received
battery_status). Until the supervisor is exported to C it is the Python supervised controller,
the same one the simulator runs. Stream loss, stale or malformed odometry and deadline misses
reach the supervisor as faults: it falls back to the PID and re-arms as in simulation.

The companion first waits --timeout seconds for a vehicle (valid odometry and battery status),
streams the offboard heartbeat for a second (PX4 engages only above 2 Hz), then flies the
manoeuvre's reference for its duration. With no vehicle, a peer publishing another type on the
topics, or a malformed sample before the flight: one line and exit status 2. --json prints
final_position_error_m, deadline_miss_fraction (periods whose work overran the 20 ms period),
fallbacks and rearms with the timings. Unless CYCLONEDDS_URI is set, DDS runs on loopback only.
"""

from __future__ import annotations

from ._common import (
    add_battery_estimate_argument,
    add_link_arguments,
    finite_float,
    positive_float,
    print_json,
)

HELP = (
    "fly the supervised controller (composed in Python, its parts in C; one C entry point is "
    "to come) in real time against a vehicle on the DDS link (PX4 topics)"
)


def add_arguments(p) -> None:
    add_link_arguments(p, "the reference to fly (default relocate_2m)")
    p.add_argument(
        "--w-energy",
        type=finite_float,
        metavar="W",
        help="energy weight of the NMPC (default 0.3, as energympc run)",
    )
    add_battery_estimate_argument(p)
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="flight time [s] (default: the manoeuvre's)",
    )
    p.add_argument(
        "--timeout",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="wait this long for a vehicle on the link (default 10 s)",
    )
    p.add_argument(
        "--stale",
        type=positive_float,
        default=0.05,
        metavar="S",
        help="odometry older than S s is stale: a fault (default 0.05)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args) -> int:
    from ..link.fly import FlyOptions, fly

    opts = FlyOptions(manoeuvre=args.manoeuvre, manoeuvres_file=args.manoeuvres,
                      params_file=args.params, constraints_file=args.constraints,
                      battery_estimate=args.battery_estimate, w_energy=args.w_energy,
                      domain_id=args.domain, timeout_s=args.timeout, duration_s=args.duration,
                      stale_s=args.stale, record=args.record, priority=args.priority)  # fmt: skip
    out = fly(opts)
    if args.json:
        print_json(out)
    else:
        print(f"fly: final position error {out['final_position_error_m']:.4f} m, deadline misses "
              f"{out['deadline_misses']} of {out['periods']} periods, {out['fallbacks']} "
              f"fallback(s), {out['rearms']} re-arm(s)")  # fmt: skip
    return 0
