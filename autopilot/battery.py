"""A simple battery model of the simulated vehicle (a 4S LiPo), stepped on sim time.

The current drawn is the hover current, plus a term in the horizontal speed squared
(induced and parasitic power grow with it) and one in the climb rate, or the idle current
with the motors stopped. The charge used integrates it; the remaining fraction is
``1 - used / BAT1_CAPACITY`` (the capacity parameter is read at every step, so a test or
a bench can shrink it mid-flight). The cell voltage falls linearly from 4.2 V (full) to
3.5 V (empty), less the internal resistance's drop. With the defaults the 5000 mAh pack
hovers 20 minutes, as ``fdm.multirotor.LinearBattery`` does.
"""

from __future__ import annotations

from dataclasses import dataclass

CELLS = 4


@dataclass(frozen=True)
class BatteryModelParams:
    """Current draw (A) by flight state and the pack's electrical constants."""

    hover_current_a: float = 15.0
    idle_current_a: float = 0.2
    speed_current_a_per_m2_s2: float = 0.05
    climb_current_a_per_m_s: float = 2.0
    internal_resistance_ohm: float = 0.02
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.5


@dataclass(frozen=True)
class BatteryReading:
    """One reading: charge fraction 0..1, pack voltage, current, charge used."""

    remaining: float
    voltage_v: float
    current_a: float
    consumed_mah: float


class BatteryModel:
    """The pack's state; :meth:`step` advances it (see the module docstring)."""

    def __init__(self, params: BatteryModelParams | None = None) -> None:
        self.params = params or BatteryModelParams()
        self.consumed_mah = 0.0

    def step(
        self,
        dt_s: float,
        capacity_mah: float,
        motors_on: bool,
        speed_m_s: float,
        climb_m_s: float,
    ) -> BatteryReading:
        """Draw the current of this flight state for ``dt_s``; the reading after it."""
        p = self.params
        if motors_on:
            current = (
                p.hover_current_a
                + p.speed_current_a_per_m2_s2 * speed_m_s * speed_m_s
                + p.climb_current_a_per_m_s * max(climb_m_s, 0.0)
            )
        else:
            current = p.idle_current_a
        self.consumed_mah += current * dt_s / 3.6
        remaining = min(max(1.0 - self.consumed_mah / capacity_mah, 0.0), 1.0)
        cell = p.cell_empty_v + (p.cell_full_v - p.cell_empty_v) * remaining
        voltage = CELLS * cell - p.internal_resistance_ohm * current
        return BatteryReading(remaining, voltage, current, self.consumed_mah)
