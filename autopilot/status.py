"""What the endpoint's collaborators share: the vehicle status and the command-result types.

PX4's modules talk through uORB topics; here :class:`~autopilot.protocol.Endpoint` hands
one :class:`VehicleStatus` to its collaborators (:mod:`autopilot.commander`,
:mod:`autopilot.navigator`, :mod:`autopilot.offboard`, :mod:`autopilot.reports`): the
flight mode, arming and crash state (PX4's ``vehicle_status``), home (``home_position``),
and the newest vehicle snapshot and clock. The commander writes mode, arming and crash;
the endpoint writes home, snapshot and clock; everyone reads.

A command handler returns a :data:`CommandResult`: the MAV_RESULT, a reason (sent as a
STATUSTEXT when not empty) and extra replies, where link ``-1`` means the link the command
came in on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, overload

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import Reply
from autopilot.modes import FlightMode
from autopilot.snapshot import Clock, VehicleSnapshot

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

#: (MAV_RESULT, reason, extra replies with link -1 = the asker)
CommandResult = tuple[int, str, list[Reply]]
#: A command handler: the seven COMMAND_LONG parameters (COMMAND_INT's x/y in degrees).
CommandHandler = Callable[[tuple[float, ...]], CommandResult]


@dataclass
class VehicleStatus:
    """The shared state (see the module docstring).

    ``changed`` is set on every mode, arming or crash change: the endpoint then sends an
    extra HEARTBEAT at once (and clears it). ``home_north_m``/``home_east_m`` are in the
    world frame; MAVLink's local frame has its origin there.
    """

    home_north_m: float
    home_east_m: float
    mode: FlightMode = FlightMode.HOLD
    armed: bool = False
    crashed: bool = False
    home_set: bool = False
    snapshot: VehicleSnapshot | None = None
    clock: Clock = Clock(0.0, 0.0)
    changed: bool = True

    def local(self, north_m: float, east_m: float) -> tuple[float, float]:
        """World-frame (north_m, east_m) in MAVLink's local frame (origin at home)."""
        return north_m - self.home_north_m, east_m - self.home_east_m


def statustext(mav: mavlink.MAVLink, severity: int, text: str) -> mavlink.MAVLink_message:
    """A STATUSTEXT (the text cut to MAVLink's 50 bytes)."""
    return mav.statustext_encode(severity, text.encode()[:50])


T = TypeVar("T")


class StatusField(Generic[T]):
    """An attribute that is the field ``name`` of its owner's ``status`` (a VehicleStatus).

    For the endpoint's public state (``endpoint.mode`` is ``endpoint.status.mode``).
    """

    def __init__(self, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, owner: None, cls: type) -> StatusField[T]: ...
    @overload
    def __get__(self, owner: Any, cls: type) -> T: ...
    def __get__(self, owner: Any, cls: type) -> Any:
        """The status field (the descriptor itself on the class)."""
        return self if owner is None else getattr(owner.status, self.name)

    def __set__(self, owner: Any, value: T) -> None:
        """Write the status field."""
        setattr(owner.status, self.name, value)
