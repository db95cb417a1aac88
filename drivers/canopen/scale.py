"""Units at the edge: encoder increments to rad / m, N·m / N to 0.1 % of rated torque.

The factors come from each drive's own object dictionary (read by SDO at open), so a drive
commissioned for another gearbox converts correctly or is refused, never silently mis-scaled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

INT16 = (-32768, 32767)


@dataclass(frozen=True)
class AxisScale:
    """Conversion factors of one axis."""

    si_per_increment: float  # rad or m per encoder increment (0x6064), per increment/s (0x606C)
    si_per_permille: float  # N·m or N of joint torque / force per 0.1 % of rated torque (0x6071)
    max_permille: int  # the drive's own torque limit 0x6072

    @staticmethod
    def from_objects(name: str, encoder: tuple[int, int], gear: tuple[int, int], feed: tuple[int, int],
                     rated_torque_mnm: int, max_permille: int) -> AxisScale:
        """encoder = 0x608F (increments, motor revolutions), gear = 0x6091 (motor revolutions,
        shaft revolutions), feed = 0x6092 (micrometres or microradians, shaft revolutions),
        rated torque = 0x6076 in mN·m, max_permille = 0x6072."""
        for what, (a, b) in (("0x608F encoder resolution", encoder), ("0x6091 gear ratio", gear),
                             ("0x6092 feed constant", feed)):
            if a <= 0 or b <= 0:
                raise ValueError(f"{name}: {what} is {a}/{b}; both parts must be positive")
        if rated_torque_mnm <= 0:
            raise ValueError(f"{name}: 0x6076 rated torque is {rated_torque_mnm} mN·m; must be positive")
        motor_revs_per_increment = encoder[1] / encoder[0]
        shaft_revs_per_motor_rev = gear[1] / gear[0]
        si_per_shaft_rev = feed[0] / feed[1] * 1e-6
        si_per_increment = motor_revs_per_increment * shaft_revs_per_motor_rev * si_per_shaft_rev
        # power balance: joint torque x joint speed = motor torque x motor speed
        joint_per_motor_torque = 2 * math.pi * (gear[0] / gear[1]) / si_per_shaft_rev
        si_per_permille = rated_torque_mnm * 1e-3 * 1e-3 * joint_per_motor_torque
        return AxisScale(si_per_increment, si_per_permille, max_permille)

    def permille(self, name: str, torque: float) -> int:
        """The nearest 0.1 % step (ties to even); out of the INT16 range is an error naming the axis."""
        value = round(torque / self.si_per_permille) if math.isfinite(torque) else None
        if value is None or not INT16[0] <= value <= INT16[1]:
            raise ValueError(f"{name}: torque {torque:g} is {value} x 0.1 % of rated torque, outside the "
                             f"INT16 range of 0x6071 (|torque| <= {INT16[1] * self.si_per_permille:g})")
        return value
