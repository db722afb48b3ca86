"""The AX-12A control table and its unit conversions.

Addresses, sizes, access and initial values are the ROBOTIS e-manual's AX-12A page
(``docs/en/dxl/ax/ax-12a.md``), cross-checked with dynamixel-workbench ``items_AX`` and pypot;
ranges are from the e-manual's per-item includes (``reference/dynamixel.md`` §2). The table is
50 bytes (0-49). Bytes 10, 19, 20-23 and 45 hold no item on the AX-12A (10/19/45 are reserved,
20-23 were calibration words on the 2006 AX-12 only) and are treated as reserved.

EEPROM items persist and may only be written with Torque Enable (24) = 0 and Lock (47) = 0;
RAM items reset at power-on. Items whose ``default`` is None are set at power-on from elsewhere
(Goal Position = Present Position, Torque Limit = Max Torque) or by the hardware.

Units and sign conventions, decided once (SPEC §7):

* position: 1023 counts span 300 deg (0.2933 deg = 5.118 mrad per count, the pypot scale);
  the joint zero is ``zero = 512`` counts by default, so 0 counts = -150.15 deg and
  1023 counts = +149.85 deg. Counts grow counter-clockwise (seen from the horn).
* speed and load are sign-magnitude: bit 10 set = clockwise, returned here as negative.
  Speed unit 0.111 rpm; load unit ~0.1 % of the maximum torque, which is the 1.5 N m stall
  torque at 12 V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping

from jaxuvms.hardware.protocol import ValueRangeError, check_range

TABLE_SIZE = 50
RESERVED_ADDRESSES = frozenset({10, 19, 20, 21, 22, 23, 45})
MODEL_NUMBER = 12

POSITION_MAX = 1023
POSITION_SPAN_DEG = 300.0
DEG_PER_COUNT = POSITION_SPAN_DEG / POSITION_MAX
RAD_PER_COUNT = math.radians(DEG_PER_COUNT)
ZERO_COUNTS = 512
SPEED_UNIT_RPM = 0.111
RAD_S_PER_SPEED_UNIT = SPEED_UNIT_RPM * 2.0 * math.pi / 60.0
STALL_TORQUE_NM = 1.5  # at 12 V, 1.5 A
MAGNITUDE_MAX = 1023  # low 10 bits of a sign-magnitude speed/load
DIRECTION_BIT = 0x400  # bit 10: clockwise


@dataclass(frozen=True)
class Item:
    """One control-table item: ``size`` bytes little endian at ``address``."""

    name: str
    address: int
    size: int
    area: str  # "EEPROM" or "RAM"
    writable: bool
    default: int | None
    minimum: int
    maximum: int
    unit: str = ""

    @property
    def addresses(self) -> range:
        return range(self.address, self.address + self.size)

    def validate(self, value) -> int:
        """``value`` as an int, or :class:`ValueRangeError` naming the item and its range."""
        return check_range(self.name, value, self.minimum, self.maximum, self.unit)

    def encode(self, value) -> bytes:
        return self.validate(value).to_bytes(self.size, "little")

    def decode(self, data: bytes) -> int:
        if len(data) != self.size:
            raise ValueRangeError(f"{self.name} takes {self.size} bytes, got {len(data)}")
        return int.from_bytes(bytes(data), "little")


def _eeprom(name, address, size, default, minimum, maximum, unit="", writable=True):
    return Item(name, address, size, "EEPROM", writable, default, minimum, maximum, unit)


def _ram(name, address, size, default, minimum, maximum, unit="", writable=True):
    return Item(name, address, size, "RAM", writable, default, minimum, maximum, unit)


ITEMS: tuple[Item, ...] = (
    _eeprom("model_number", 0, 2, MODEL_NUMBER, 0, 0xFFFF, writable=False),
    _eeprom("firmware_version", 2, 1, None, 0, 0xFF, writable=False),
    _eeprom("id", 3, 1, 1, 0, 253),
    _eeprom("baud_rate", 4, 1, 1, 0, 254, "(bps = 2000000 / (value + 1))"),
    _eeprom("return_delay_time", 5, 1, 250, 0, 254, "x 2 us"),
    _eeprom("cw_angle_limit", 6, 2, 0, 0, POSITION_MAX, "counts"),
    _eeprom("ccw_angle_limit", 8, 2, POSITION_MAX, 0, POSITION_MAX, "counts"),
    _eeprom("temperature_limit", 11, 1, 70, 0, 100, "deg C"),
    _eeprom("min_voltage_limit", 12, 1, 60, 50, 250, "x 0.1 V"),
    _eeprom("max_voltage_limit", 13, 1, 140, 50, 250, "x 0.1 V"),
    _eeprom("max_torque", 14, 2, 1023, 0, 1023, "x 0.1 %"),
    _eeprom("status_return_level", 16, 1, 2, 0, 2),
    _eeprom("alarm_led", 17, 1, 36, 0, 127, "(error-bit mask)"),
    _eeprom("shutdown", 18, 1, 36, 0, 127, "(error-bit mask)"),
    _ram("torque_enable", 24, 1, 0, 0, 1),
    _ram("led", 25, 1, 0, 0, 1),
    _ram("cw_compliance_margin", 26, 1, 1, 0, 255, "counts"),
    _ram("ccw_compliance_margin", 27, 1, 1, 0, 255, "counts"),
    _ram("cw_compliance_slope", 28, 1, 32, 0, 254, "counts"),
    _ram("ccw_compliance_slope", 29, 1, 32, 0, 254, "counts"),
    _ram("goal_position", 30, 2, None, 0, POSITION_MAX, "counts"),
    # Joint mode: 0..1023 x 0.111 rpm with 0 = maximum speed (no speed control);
    # wheel mode: 0..2047, bit 10 = clockwise, x 0.1 % output.
    _ram("moving_speed", 32, 2, 0, 0, 2047, "x 0.111 rpm (0 = max)"),
    _ram("torque_limit", 34, 2, None, 0, 1023, "x 0.1 %"),
    _ram("present_position", 36, 2, None, 0, POSITION_MAX, "counts", writable=False),
    _ram("present_speed", 38, 2, None, 0, 2047, "x 0.111 rpm, bit 10 = CW", writable=False),
    _ram("present_load", 40, 2, None, 0, 2047, "x 0.1 %, bit 10 = CW", writable=False),
    _ram("present_voltage", 42, 1, None, 0, 255, "x 0.1 V", writable=False),
    _ram("present_temperature", 43, 1, None, 0, 255, "deg C", writable=False),
    _ram("registered", 44, 1, 0, 0, 1, writable=False),
    _ram("moving", 46, 1, 0, 0, 1, writable=False),
    _ram("lock", 47, 1, 0, 0, 1),  # 1 locks the EEPROM until power-off
    _ram("punch", 48, 2, 32, 0x20, 0x3FF, "x 0.1 %"),
)
BY_NAME: dict[str, Item] = {it.name: it for it in ITEMS}
_BY_ADDRESS: dict[int, Item] = {a: it for it in ITEMS for a in it.addresses}


def item(name: str) -> Item:
    """The item called ``name`` (snake case, e.g. ``"goal_position"``)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueRangeError(f"no AX-12A control-table item {name!r}; items are "
                              f"{', '.join(BY_NAME)}") from None


def items_in(address: int, length: int) -> list[Item]:
    """Items with at least one byte in ``[address, address + length)``, in address order."""
    found = []
    for a in range(address, address + length):
        it = _BY_ADDRESS.get(a)
        if it is not None and (not found or found[-1] is not it):
            found.append(it)
    return found


def check_block(address: int, length: int) -> None:
    """Raise unless ``[address, address + length)`` lies inside the 50-byte table."""
    check_range("address", address, 0, TABLE_SIZE - 1)
    check_range(f"length at address {address}", length, 1, TABLE_SIZE - address, "bytes")


def encode_items(values: Mapping[str, int]) -> tuple[int, bytes]:
    """Validate and pack items into one contiguous block: ``(start address, data)``.

    The items must be adjacent in the table (no gap, no reserved byte), e.g. goal position,
    moving speed and torque limit at 30-35.
    """
    if not values:
        raise ValueRangeError("need at least one item to encode, got none")
    ordered = sorted((item(name) for name in values), key=lambda it: it.address)
    for before, after in zip(ordered, ordered[1:]):
        if before.address + before.size != after.address:
            raise ValueRangeError(f"items {before.name} ({before.address}) and {after.name} "
                                  f"({after.address}) are not adjacent; one WRITE covers a "
                                  f"contiguous block")
    return ordered[0].address, b"".join(it.encode(values[it.name]) for it in ordered)


def decode_block(address: int, data: bytes) -> dict[str, int]:
    """Raw values of every item lying wholly inside ``data`` read from ``address``."""
    end = address + len(data)
    return {it.name: it.decode(data[it.address - address:it.address - address + it.size])
            for it in items_in(address, len(data))
            if it.address >= address and it.address + it.size <= end}


def span(names: Iterable[str]) -> tuple[int, int]:
    """``(address, length)`` of the smallest block covering the named items (for one READ)."""
    chosen = [item(n) for n in names]
    if not chosen:
        raise ValueRangeError("need at least one item name, got none")
    start = min(it.address for it in chosen)
    return start, max(it.address + it.size for it in chosen) - start


# --- sign-magnitude (present speed, present load, wheel-mode moving speed) ----------------------


def decode_direction(raw: int) -> int:
    """Sign-magnitude 0..2047 -> signed -1023..1023 (bit 10 = clockwise = negative)."""
    raw = check_range("sign-magnitude value", raw, 0, 2047)
    magnitude = raw & MAGNITUDE_MAX
    return -magnitude if raw & DIRECTION_BIT else magnitude


def encode_direction(value: int) -> int:
    """Signed -1023..1023 -> sign-magnitude 0..2047 (negative = clockwise = bit 10)."""
    value = check_range("signed speed/load", value, -MAGNITUDE_MAX, MAGNITUDE_MAX)
    return (-value | DIRECTION_BIT) if value < 0 else value


def _rounded(name: str, value: float, scale: float, allowed: str, offset: float = 0.0) -> int:
    """``round(offset + value * scale)``, or :class:`ValueRangeError` naming ``allowed`` if
    ``value`` is not a number, nan or infinite, or the scaled value overflows: every
    physical-unit -> register conversion rounds through this, so nan, inf and 1e308 get the
    same typed error as any value out of range."""
    try:
        scaled = offset + float(value) * scale
    except (TypeError, ValueError):
        raise ValueRangeError(f"{name} must be a number; allowed {allowed}, got "
                              f"{value!r}") from None
    if not math.isfinite(scaled):
        raise ValueRangeError(f"{name} = {value} is out of range; allowed {allowed}")
    return round(scaled)


# --- position ------------------------------------------------------------------------------------


def position_to_rad(counts: int, zero: float = ZERO_COUNTS) -> float:
    """Counts 0..1023 -> joint angle in rad, 0 rad at ``zero`` counts."""
    return (check_range("position", counts, 0, POSITION_MAX, "counts") - zero) * RAD_PER_COUNT


def rad_to_position(angle_rad: float, zero: float = ZERO_COUNTS) -> int:
    """Joint angle in rad -> nearest count; raises outside the 0..1023 count range (nan and
    inf included)."""
    lo, hi = -zero * RAD_PER_COUNT, (POSITION_MAX - zero) * RAD_PER_COUNT
    allowed = f"{lo:.4f}..{hi:.4f} rad (0..1023 counts, zero at {zero})"
    counts = _rounded("angle", angle_rad, 1 / RAD_PER_COUNT, allowed, offset=zero)
    if not 0 <= counts <= POSITION_MAX:
        raise ValueRangeError(f"angle = {angle_rad:.4f} rad is out of range; allowed {allowed}")
    return counts


def position_to_deg(counts: int, zero: float = ZERO_COUNTS) -> float:
    """Counts 0..1023 -> joint angle in degrees, 0 deg at ``zero`` counts."""
    return (check_range("position", counts, 0, POSITION_MAX, "counts") - zero) * DEG_PER_COUNT


def deg_to_position(angle_deg: float, zero: float = ZERO_COUNTS) -> int:
    """Joint angle in degrees -> nearest count; raises outside the 0..1023 count range."""
    return rad_to_position(math.radians(angle_deg), zero)


# --- speed, load, torque -------------------------------------------------------------------------


def speed_to_rad_s(raw: int) -> float:
    """Present Speed (sign-magnitude, 0.111 rpm units) -> rad/s, counter-clockwise positive."""
    return decode_direction(raw) * RAD_S_PER_SPEED_UNIT


def rad_s_to_speed(speed_rad_s: float) -> int:
    """rad/s -> sign-magnitude register value (0.111 rpm units; clockwise sets bit 10).

    For Moving Speed in joint mode only the magnitude counts, and 0 means *maximum* speed.
    """
    limit = MAGNITUDE_MAX * RAD_S_PER_SPEED_UNIT
    allowed = f"-{limit:.3f}..{limit:.3f} rad/s (1023 x 0.111 rpm)"
    units = _rounded("speed", speed_rad_s, 1 / RAD_S_PER_SPEED_UNIT, allowed)
    if abs(units) > MAGNITUDE_MAX:
        raise ValueRangeError(f"speed = {speed_rad_s:.4f} rad/s is out of range; allowed "
                              f"{allowed}")
    return encode_direction(units)


def load_to_fraction(raw: int) -> float:
    """Present Load (sign-magnitude) -> fraction of maximum torque, -1..1, CCW positive."""
    return decode_direction(raw) / MAGNITUDE_MAX


def load_to_nm(raw: int) -> float:
    """Present Load -> N m, scaling full load to the 1.5 N m stall torque (the servo infers
    load from its drive output; the e-manual warns it is not a torque measurement)."""
    return load_to_fraction(raw) * STALL_TORQUE_NM


def torque_limit_to_nm(raw: int) -> float:
    """Torque Limit / Max Torque 0..1023 -> 0..1.5 N m."""
    return check_range("torque limit", raw, 0, 1023) * STALL_TORQUE_NM / 1023


def nm_to_torque_limit(torque_nm: float) -> int:
    """0..1.5 N m -> Torque Limit 0..1023 (nearest)."""
    if not 0.0 <= torque_nm <= STALL_TORQUE_NM:
        raise ValueRangeError(f"torque = {torque_nm} N m is out of range; allowed "
                              f"0..{STALL_TORQUE_NM} N m (torque limit 0..1023)")
    return round(torque_nm * 1023 / STALL_TORQUE_NM)


def compliance_slope_step(raw: int) -> int:
    """Compliance Slope register -> the value the servo uses (e-manual, 7 steps):
    0-3 -> 2, 4-7 -> 4, 8-15 -> 8, 16-31 -> 16, 32-63 -> 32, 64-127 -> 64, 128-254 -> 128."""
    raw = check_range("compliance slope", raw, 0, 254)
    return max(2, 1 << (raw.bit_length() - 1)) if raw else 2


# --- voltage, temperature, timing, baud ----------------------------------------------------------


def voltage_to_volts(raw: int) -> float:
    """Present Voltage / voltage limits, 0.1 V units -> V."""
    return check_range("voltage", raw, 0, 255, "x 0.1 V") / 10.0


def volts_to_voltage(volts: float) -> int:
    """V -> 0.1 V units, validated against the limit items' range 50..250 (5-25 V)."""
    return check_range("voltage", _rounded("voltage", volts, 10, "5..25 V"), 50, 250,
                       "x 0.1 V")


def temperature_to_celsius(raw: int) -> float:
    """Present Temperature / Temperature Limit: the register is in deg C."""
    return float(check_range("temperature", raw, 0, 255, "deg C"))


def celsius_to_temperature(celsius: float) -> int:
    """deg C -> Temperature Limit register, allowed 0..100 (do not exceed the default 70)."""
    return check_range("temperature limit",
                       _rounded("temperature limit", celsius, 1, "0..100 deg C"), 0, 100,
                       "deg C")


def return_delay_to_s(raw: int) -> float:
    """Return Delay Time 0..254 -> seconds (2 us per unit; the default 250 is 500 us)."""
    return check_range("return delay time", raw, 0, 254, "x 2 us") * 2e-6


def s_to_return_delay(seconds: float) -> int:
    """Seconds -> Return Delay Time register (nearest 2 us), allowed 0..508 us."""
    return check_range("return delay time",
                       _rounded("return delay time", seconds, 1 / 2e-6, "0..508 us"), 0, 254,
                       "x 2 us")


def baud_rate_to_bps(raw: int) -> float:
    """Baud Rate register -> bit/s, ``2_000_000 / (raw + 1)`` (1 -> 1 Mbps, 34 -> 57142)."""
    return 2_000_000 / (check_range("baud rate", raw, 0, 254) + 1)


def bps_to_baud_rate(bps: float, tolerance: float = 0.03) -> int:
    """bit/s -> the nearest Baud Rate register value; raises if that is more than
    ``tolerance`` (3 %, the UART margin the e-manual states) away from ``bps``."""
    if not 0 < bps < math.inf:
        raise ValueRangeError(f"baud rate = {bps} bps is out of range; allowed 7843..2000000")
    raw = min(254, max(0, round(min(2_000_000 / bps, 256)) - 1))  # min: a tiny bps -> inf
    error = abs(baud_rate_to_bps(raw) - bps) / bps
    if error > tolerance:
        raise ValueRangeError(f"baud rate = {bps} bps cannot be set: the nearest register value "
                              f"{raw} gives {baud_rate_to_bps(raw):.0f} bps "
                              f"({100 * error:.1f} % off; allowed {100 * tolerance:.0f} %)")
    return raw
