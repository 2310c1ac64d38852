"""Serve the simulator as a PX4-like vehicle on the DDS link, in real time, on loopback
(energympc/link/sitl.py): the plant, the pack, the power module's sensor model and the 28 ms
actuator delay behind the PX4 topics with the px4_msgs (v1.15) types on their ROS 2 names.

Out: /fmu/out/vehicle_odometry at 100 Hz, /fmu/out/battery_status at --battery-rate-hz. In:
/fmu/in/offboard_control_mode (direct_actuator), /fmu/in/actuator_servos (the gimbal: dR, dP) and
/fmu/in/actuator_motors (upper and lower rotor: dF +- dFdiff / 2; energympc/link/mixer.py).

The vehicle waits at the manoeuvre's initial state until the offboard heartbeat runs faster than
2 Hz and a setpoint has come; without a heartbeat for --loss-timeout seconds (PX4's COM_OF_LOSS_T)
it holds position (PX4's Hold failsafe) with its own position controller. --drop-stream
START:LEN silences the link both ways for LEN seconds from START seconds after engagement, as a
radio dropout (nothing published, everything received discarded). Unless CYCLONEDDS_URI is set,
DDS runs on the loopback interface only.
"""

from __future__ import annotations

from ._common import add_link_arguments, positive_float, print_json

HELP = "serve the simulator as a PX4-like vehicle on the DDS link (ROS 2 / px4_msgs topics)"


def add_arguments(p) -> None:
    add_link_arguments(p, "initial state and wind of this manoeuvre (default relocate_2m)")
    p.add_argument("--battery-rate-hz", type=positive_float, default=10.0, metavar="HZ",
                   help="battery_status rate [Hz] (default 10, PX4 on the vehicle)")  # fmt: skip
    p.add_argument(
        "--drop-stream",
        metavar="START:LEN",
        help="silence the link for LEN s from START s after engagement",
    )
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="plant time to fly after engaging [s] (default: the manoeuvre's "
                        "duration + the loss timeout + 0.5 s)")  # fmt: skip
    p.add_argument(
        "--wait",
        type=positive_float,
        default=60.0,
        metavar="S",
        help="give up when no offboard stream engaged within S s (default 60)",
    )
    p.add_argument(
        "--loss-timeout",
        type=positive_float,
        default=1.0,
        metavar="S",
        help="offboard loss timeout [s], PX4's COM_OF_LOSS_T (default 1.0)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="seed of the wind and the sensor noise (default 0)",
    )
    p.add_argument(
        "--log",
        metavar="CSV",
        help="write the power module's samples (t_s, voltage_v, current_a, published)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args) -> int:
    from ..link.sitl import SitlOptions, serve

    opts = SitlOptions(manoeuvre=args.manoeuvre, manoeuvres_file=args.manoeuvres,
                       params_file=args.params, constraints_file=args.constraints,
                       domain_id=args.domain, battery_rate_hz=args.battery_rate_hz,
                       drop_stream=args.drop_stream, duration_s=args.duration,
                       wait_s=args.wait, loss_timeout_s=args.loss_timeout, record=args.record,
                       log=args.log, seed=args.seed, priority=args.priority)  # fmt: skip
    out = serve(opts)
    if args.json:
        print_json(out)
    else:
        print(f"sitl: {out['state']}, final position error {out['final_position_error_m']:.4f} m "
              f"(plant time {out['plant_time_s']:.2f} s); " + "; ".join(
                  f"{e['t_s']} s {e['event']}" for e in out["offboard_events"]))  # fmt: skip
    return 0
