"""One commander at a time: which source may send offboard setpoints.

A *source* is ``(link id, system id, component id, peer address)``; the address is what
the transport saw the datagram come from (None where it does not tell, e.g. TCP or a
test). The first source whose setpoint arrives while no one commands (or that starts
Offboard, see :meth:`OffboardArbiter.claim`) becomes the commander. Setpoints from any
other source are refused while the commander holds the vehicle, and each refused source
is reported (a STATUSTEXT to every link, so both the ground station and the companions
see it) at most once per ``warn_every_s`` of wall time.

The commander is released when Offboard ends (:meth:`release`, called on every mode
change away from Offboard) or, outside Offboard, when its setpoints stop for longer than
the offboard-loss window (``COM_OF_LOSS_T``, at least 0.5 s). Pure: times are passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: (link id, system id, component id, peer address or None)
Source = tuple[int, int, int, object]


def describe(source: Source) -> str:
    """Short text for a source: ``sys/comp:port``, or ``sys/comp Llink`` without an address.

    Short because a STATUSTEXT holds 50 characters.
    """
    link, sysid, compid, addr = source
    if isinstance(addr, tuple) and len(addr) == 2:
        return f"{sysid}/{compid}:{addr[1]}"
    return f"{sysid}/{compid} L{link}"


@dataclass
class OffboardArbiter:
    """Decides per setpoint whether its source is the commander (see the module docstring)."""

    warn_every_s: float = 1.0
    commander: Source | None = None
    last_setpoint_wall_s: float = float("-inf")
    refused: int = 0
    _warned_s: dict[Source, float] = field(default_factory=dict)

    def claim(self, source: Source, now_wall_s: float) -> None:
        """``source`` starts Offboard: it commands unless another source already does."""
        if self.commander is None:
            self.commander = source
            self.last_setpoint_wall_s = now_wall_s

    def release(self) -> None:
        """Offboard ended: the next setpoint source may command."""
        self.commander = None

    def admit(
        self,
        source: Source,
        now_wall_s: float,
        offboard: bool,
        window_s: float,
        claim: bool = True,
    ) -> tuple[bool, str | None]:
        """(accepted, warning or None) for a setpoint from ``source`` at ``now_wall_s``.

        ``offboard``: the vehicle is in Offboard now; ``window_s``: the setpoint-loss window;
        ``claim`` False (a setpoint type the endpoint does not fly): an accepted source does
        not become the commander, a foreign one is still refused and reported.
        """
        cmd = self.commander
        stale = now_wall_s - self.last_setpoint_wall_s > window_s
        if cmd is None or cmd == source or (not offboard and stale):
            if claim:
                self.commander = source
                self.last_setpoint_wall_s = now_wall_s
            return True, None
        self.refused += 1
        last = self._warned_s.get(source, float("-inf"))
        if now_wall_s - last < self.warn_every_s:
            return False, None
        self._warned_s[source] = now_wall_s
        return False, f"2nd commander {describe(source)} refused ({describe(cmd)})"
