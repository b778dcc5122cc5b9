"""The MAVLink parameter protocol over a :class:`~autopilot.params.ParamTable`.

PX4's mavlink parameters module, as a collaborator of :class:`autopilot.protocol.Endpoint`:
PARAM_REQUEST_LIST (every parameter, ``param_index`` = table position),
PARAM_REQUEST_READ (by name or index), PARAM_SET (validated against the spec; a refused
write answers a STATUSTEXT and the unchanged value, an accepted one the new value on every
link). Values travel in PX4's byte-wise encoding (:func:`autopilot.params.encode_value`).
It does no I/O; replies are ``(link, message)`` pairs, link ``None`` = every link.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import Reply
from autopilot.params import ParamTable, decode_value, encode_value


def param_name(raw: Any) -> str:
    """The parameter name of a ``param_id`` field (bytes or str, NUL-padded)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class ParamProtocol:
    """Answers the parameter messages; ``on_change(name)`` runs after each accepted write.

    ``statustext(severity, text)`` builds the endpoint's STATUSTEXT message.
    """

    def __init__(
        self,
        mav: mavlink.MAVLink,
        params: ParamTable,
        statustext: Callable[[int, str], mavlink.MAVLink_message],
        on_change: Callable[[str], None],
    ) -> None:
        self.mav = mav
        self.params = params
        self._statustext = statustext
        self._on_change = on_change

    def value_message(self, name: str) -> mavlink.MAVLink_message:
        """PARAM_VALUE of ``name`` now."""
        spec = self.params.spec(name)
        value, ptype = encode_value(spec, self.params[name])
        return self.mav.param_value_encode(
            name.encode(), value, ptype, len(self.params), self.params.index_of(name)
        )

    def _warn(self, link: int, text: str) -> Reply:
        return (link, self._statustext(mavlink.MAV_SEVERITY_WARNING, text))

    def handle_request_list(self, msg: Any, link: int) -> list[Reply]:
        """Every parameter, in table order, to the asking link."""
        del msg
        return [(link, self.value_message(s.name)) for s in self.params.specs]

    def handle_request_read(self, msg: Any, link: int) -> list[Reply]:
        """One parameter by index (>= 0) or name; a STATUSTEXT when there is none."""
        name = param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                return [self._warn(link, f"no parameter with index {msg.param_index}")]
            name = self.params.specs[msg.param_index].name
        if name not in self.params:
            return [self._warn(link, f"unknown parameter {name}")]
        return [(link, self.value_message(name))]

    def handle_set(self, msg: Any, link: int) -> list[Reply]:
        """Write a parameter; the new value to every link, or the refusal to the asker."""
        name = param_name(msg.param_id)
        if name not in self.params:
            return [self._warn(link, f"unknown parameter {name}")]
        value = decode_value(self.params.spec(name), msg.param_value, msg.param_type)
        why = self.params.set(name, value)
        if why is not None:  # the unchanged value: the set failed
            return [self._warn(link, f"param refused: {why}"), (link, self.value_message(name))]
        self._on_change(name)
        return [(None, self.value_message(name))]
