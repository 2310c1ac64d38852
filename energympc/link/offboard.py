"""When the simulated vehicle flies the offboard stream (PX4 v1.15's rules, as ``energympc
sitl`` models them):

    waiting  --(stream faster than min_rate_hz and an actuator setpoint received)-->  offboard
    offboard --(no heartbeat for longer than loss_timeout_s, PX4's COM_OF_LOSS_T)-->  failsafe
    failsafe --(the stream faster than min_rate_hz again, and a new setpoint)-->      offboard

The stream is the ``offboard_control_mode`` heartbeat with ``direct_actuator`` set; it runs
faster than ``min_rate_hz`` (2 Hz, PX4's requirement before it engages) when its last two
heartbeats are less than 1 / min_rate_hz apart and the last is younger than that. A slower
stream is refused (logged once). Until the loss timeout the vehicle keeps flying the last
setpoint it received, as PX4 does.

The failsafe modelled is PX4's Hold (COM_OBL_RC_ACT: position hold where the loss was
declared), flown by the vehicle's own position controller. Unlike PX4, which would then wait
for a mode-switch command (``vehicle_command``, not carried on this link), the vehicle returns
to offboard by itself when the stream comes back.
"""

from __future__ import annotations

from dataclasses import dataclass, field

WAITING, OFFBOARD, FAILSAFE = "waiting", "offboard", "failsafe"


@dataclass
class OffboardState:
    """The mode of the vehicle's offboard logic (module docstring); times [s] on one clock.

    Example::

        s = OffboardState()
        s.heartbeat(0.00); s.heartbeat(0.02); s.setpoint(0.02)
        s.update(0.021)        # "offboard"
        s.update(1.03)         # "failsafe" (no heartbeat for 1.01 s > 1.0 s)
    """

    loss_timeout_s: float = 1.0
    min_rate_hz: float = 2.0
    mode: str = WAITING
    events: list = field(default_factory=list)  # (t [s], what)
    _beats: tuple = (None, None)  # the last two heartbeat times
    _setpoint_t: float | None = None
    _refused: bool = False

    def heartbeat(self, t: float) -> None:
        self._beats = (self._beats[1], t)

    def setpoint(self, t: float) -> None:
        self._setpoint_t = t

    def stream_fast(self, t: float) -> bool:
        """The heartbeat stream runs faster than ``min_rate_hz`` at ``t``."""
        prev, last = self._beats
        gap = 1.0 / self.min_rate_hz
        return prev is not None and last - prev < gap and t - last < gap

    def update(self, t: float) -> str:
        """The mode at ``t`` after this instant's transitions."""
        prev, last = self._beats
        if self.mode == OFFBOARD:
            if last is None or t - last > self.loss_timeout_s:
                self._switch(t, FAILSAFE, f"offboard lost: no heartbeat for more than "
                                          f"{self.loss_timeout_s:g} s, hold")  # fmt: skip
            return self.mode
        fresh = self._setpoint_t is not None and (
            self.mode == WAITING or (last is not None and self._setpoint_t >= self._lost_t)
        )
        if self.stream_fast(t) and fresh:
            self._switch(t, OFFBOARD, "offboard engaged")
        elif prev is not None and last - prev >= 1.0 / self.min_rate_hz and not self._refused:
            self._refused = True
            self.events.append((t, f"offboard refused: heartbeat {1.0 / (last - prev):.2g} Hz, "
                                   f"expected faster than {self.min_rate_hz:g} Hz"))  # fmt: skip
        return self.mode

    @property
    def _lost_t(self) -> float:
        return max((t for t, e in self.events if e.startswith("offboard lost")), default=0.0)

    def _switch(self, t: float, mode: str, what: str) -> None:
        self.mode = mode
        self.events.append((t, what))
