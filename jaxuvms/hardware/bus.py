"""A Protocol 1.0 servo bus over any serial-like port, with timeouts and bounded retries.

``ServoBus`` needs from its port only what pyserial's ``serial.Serial`` offers: ``write``,
``read(n)`` that returns fewer bytes when its ``timeout`` expires, ``reset_input_buffer``, the
``timeout`` attribute and ``close``. :func:`open_serial` opens a real port (U2D2), and
:class:`jaxuvms.hardware.virtual.VirtualPort` is the in-process stand-in.

One transaction (``reference/dynamixel.md`` §3.5, §5.5): flush stale input, write the
instruction (and, on an adapter that echoes, read back and check the echo), then -- if the
servo answers it -- read the 4-byte head ``FF FF ID LEN`` and the rest it announces, skipping
garbage before a header and discarding well-formed statuses from other IDs (late replies to
earlier requests), and validate the status strictly
(:func:`jaxuvms.hardware.protocol.parse_status`). A timeout, a malformed status or a status
flagging an instruction checksum error is retried up to ``retries`` times; other error bits
raise :class:`ServoError` at once (retrying cannot clear an overload). A failure of the port
itself -- what pyserial and the tty layer raise when the adapter is unplugged or the pty's other
end closes (``serial.SerialException``, ``OSError``, ``termios.error``) -- is raised as
:class:`PortError` and never retried.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from typing import Callable, Iterable, Mapping, NamedTuple

from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware.protocol import (BROADCAST_ID, HEADER, ChecksumError, DynamixelError,
                                       ErrorFlag, Instruction, ProtocolError, ServoError,
                                       ServoTimeoutError, Status, ValueRangeError, build_action,
                                       build_ping, build_read, build_reg_write, build_sync_write,
                                       build_write, checksum, decode_packet, parse_status,
                                       status_expected)

try:
    import termios
except ImportError:  # not POSIX: pyserial raises SerialException (an OSError) only
    _PORT_ERRORS: tuple[type[BaseException], ...] = (OSError,)
else:
    _PORT_ERRORS = (OSError, termios.error)  # termios.error is no OSError (tcflush on a dead pty)

log = logging.getLogger(__name__)

STATE_ADDRESS = ct.item("present_position").address  # 36: position, speed, load, voltage, temp
_SRL_ADDRESS = ct.item("status_return_level").address


class PortError(DynamixelError):
    """The serial port itself failed (unplugged adapter, closed port, the pty's other end gone):
    a ``serial.SerialException``, ``OSError`` or ``termios.error`` from a port call."""


def _port_error(exc: BaseException) -> PortError:
    kind = type(exc)
    name = kind.__name__ if kind.__module__ in ("builtins", "serial.serialutil") else (
        f"{kind.__module__}.{kind.__name__}")  # termios.error
    args = exc.args  # OSError and termios.error carry (errno, text)
    text = (f"{args[1]} (errno {args[0]})" if len(args) == 2 and isinstance(args[0], int)
            else str(exc) or "no detail")
    return PortError(f"the port failed: {name}: {text}")


class TorqueOff(NamedTuple):
    """Torque Enable read back from one servo after the shutdown broadcast."""

    confirmed: bool
    why: str = ""  # why it is not confirmed; when confirmed, error bits the status carried

    def __str__(self) -> str:
        if self.confirmed:
            return "torque off confirmed" + (f" ({self.why})" if self.why else "")
        return f"torque off NOT confirmed ({self.why})"


@dataclass
class BusStats:
    """Counters since the bus was opened (``transactions`` = operations expecting a status)."""

    transactions: int = 0
    packets_sent: int = 0
    retries: int = 0
    timeouts: int = 0
    checksum_errors: int = 0
    protocol_errors: int = 0
    servo_checksum_errors: int = 0  # statuses saying *our* instruction arrived corrupted
    servo_errors: int = 0
    echoes: int = 0  # adapter echoes read back (echo=True)
    stale_replies: int = 0  # well-formed statuses from another ID, discarded
    discarded_bytes: int = 0  # garbage skipped before a header
    failures: int = 0  # operations that ran out of retries

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True)
class ServoReading:
    """One contiguous READ from Present Position (36), raw units (see ``control_table``)."""

    servo_id: int
    position: int  # counts 0..1023
    speed: int  # signed, 0.111 rpm units, counter-clockwise positive
    load: int | None = None  # signed, ~0.1 % of max torque, counter-clockwise positive
    voltage: int | None = None  # 0.1 V
    temperature: int | None = None  # deg C
    error: ErrorFlag = ErrorFlag(0)

    @classmethod
    def from_status(cls, status: Status) -> "ServoReading":
        """Decode 4, 6 or 8 bytes read at address 36 (e.g. from ``ServoError.status``)."""
        values = ct.decode_block(STATE_ADDRESS, status.params)
        return cls(status.servo_id, values["present_position"],
                   ct.decode_direction(values["present_speed"]),
                   ct.decode_direction(values["present_load"]) if "present_load" in values
                   else None,
                   values.get("present_voltage"), values.get("present_temperature"),
                   status.error)


class ServoBus:
    """High-level Protocol 1.0 operations on one half-duplex bus.

    ``timeout_s`` bounds each attempt (it is set as the port's read timeout; the SDK's is
    ~34 ms, which suits the default 16 ms FTDI latency timer; with the latency timer at 1 ms,
    3-5 ms is enough). ``retries`` extra attempts follow a failed one. ``status_return_level``
    is what the servos are configured to (2 = factory); it decides whether a WRITE waits for a
    status, and is updated when this bus writes that item (a READ always waits). ``echo``
    declares an adapter that echoes every byte it sends (DIY half-duplex circuits; the U2D2 does
    not): each echo is read back and must match. ``clock`` measures the attempt deadline (pass
    ``VirtualPort.clock`` for a virtual port).
    """

    def __init__(self, port, *, timeout_s: float = 0.035, retries: int = 1,
                 status_return_level: int = 2, echo: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        if not timeout_s > 0:
            raise ValueRangeError(f"timeout_s = {timeout_s} is out of range; allowed > 0 s")
        self.port = port
        self.retries = ct.check_range("retries", retries, 0, 100)
        self.timeout_s = timeout_s
        self.clock = clock
        self.echo = echo
        self.stats = BusStats()
        self._default_srl = ct.item("status_return_level").validate(status_return_level)
        self._srl: dict[int, int] = {}
        port.timeout = timeout_s

    # -- context manager ---------------------------------------------------------------------

    def close(self) -> None:
        self.port.close()

    def __enter__(self) -> "ServoBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- transactions ------------------------------------------------------------------------

    def transaction(self, packet: bytes) -> Status | None:
        """Send one instruction packet; return its validated status, or None if none is due."""
        request = decode_packet(packet)
        srl = self._srl.get(request.servo_id, self._default_srl)
        if not (status_expected(request.code, request.servo_id, srl)
                or request.code == Instruction.READ):
            self._send(packet)
            return None
        self.stats.transactions += 1
        last: DynamixelError | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            try:
                status = self._attempt(packet)
            except ServoTimeoutError as exc:
                self.stats.timeouts += 1
                last = exc
                continue
            except ProtocolError as exc:
                if isinstance(exc, ChecksumError):
                    self.stats.checksum_errors += 1
                else:
                    self.stats.protocol_errors += 1
                last = exc
                continue
            if status.error & ErrorFlag.CHECKSUM:
                self.stats.servo_checksum_errors += 1
                last = ServoError(status)
                continue
            if status.error:
                self.stats.servo_errors += 1
                status.raise_for_error()
            return status
        self.stats.failures += 1
        if isinstance(last, ServoError):
            raise last
        raise type(last)(f"{last} (gave up after {self.retries + 1} attempts)",
                         packet=last.packet) from last

    def _send(self, packet: bytes) -> None:
        try:
            self.port.reset_input_buffer()
            self.port.write(packet)
        except _PORT_ERRORS as exc:
            raise _port_error(exc) from exc
        self.stats.packets_sent += 1
        if self.echo:
            echoed = self._read(len(packet))
            if echoed != packet:
                raise ProtocolError(f"adapter echo {echoed.hex(' ').upper() or '(none)'} does not"
                                    f" match the packet sent {packet.hex(' ').upper()}; a bus "
                                    f"collision, or an adapter that does not echo "
                                    f"(use echo=False)", packet=echoed)
            self.stats.echoes += 1

    def _read(self, size: int) -> bytes:
        try:
            return self.port.read(size)
        except _PORT_ERRORS as exc:
            raise _port_error(exc) from exc

    def _attempt(self, packet: bytes) -> Status:
        self._send(packet)
        deadline = self.clock() + self.timeout_s
        return parse_status(self._receive(packet, deadline), packet)

    def _receive(self, request: bytes, deadline: float) -> bytes:
        """Read one candidate status: resync on FF FF, skip statuses from other IDs."""
        buf = bytearray()
        received = 0  # bytes since the last skipped status, to tell "silent" from "truncated"

        def fill(size: int) -> None:
            nonlocal received
            while len(buf) < size:
                if self.clock() > deadline:
                    break
                want = size - len(buf)
                chunk = self._read(want)
                buf.extend(chunk)
                received += len(chunk)
                if len(chunk) < want:
                    break
            if len(buf) >= size:
                return
            request_id, instruction = request[2], Instruction(request[4]).name
            if not received:
                raise ServoTimeoutError(f"servo {request_id}: no status packet for {instruction}"
                                        f" within {1e3 * self.timeout_s:.1f} ms")
            raise ProtocolError(f"servo {request_id}: status for {instruction} truncated, got "
                                f"{len(buf)} of {size} bytes within "
                                f"{1e3 * self.timeout_s:.1f} ms", packet=bytes(buf))

        while True:
            fill(4)
            start = buf.find(HEADER)
            if start != 0 or buf[2] == 0xFF:  # garbage first, or FF FF FF: resync one byte on
                drop = 1 if start == 0 else (start if start > 0 else len(buf) - 1)
                del buf[:drop]
                self.stats.discarded_bytes += drop
                continue
            size = buf[3] + 4
            fill(size)
            candidate = bytes(buf[:size])
            if candidate[2] == request[2] or candidate[-1] != checksum(candidate[2:-1]):
                return candidate
            del buf[:size]
            self.stats.stale_replies += 1
            received = len(buf)

    # -- operations --------------------------------------------------------------------------

    def ping(self, servo_id: int) -> Status:
        """PING: answered at any Status Return Level; raises if the servo is silent."""
        return self.transaction(build_ping(servo_id))

    def read(self, servo_id: int, address: int, length: int) -> bytes:
        """READ ``length`` raw bytes from ``address`` (one transaction)."""
        ct.check_block(address, length)
        return self.transaction(build_read(servo_id, address, length)).params

    def read_items(self, servo_id: int, *names: str) -> dict[str, int]:
        """Raw values of the named items from ONE READ spanning them all."""
        address, length = ct.span(names)
        values = ct.decode_block(address, self.read(servo_id, address, length))
        return {name: values[name] for name in names}

    def read_state(self, servo_id: int, *, load: bool = True,
                   telemetry: bool = False) -> ServoReading:
        """Position and speed (+ load, + voltage and temperature with ``telemetry``) in ONE
        READ of 4, 6 or 8 bytes at address 36."""
        length = 8 if telemetry else 6 if load else 4
        status = self.transaction(build_read(servo_id, STATE_ADDRESS, length))
        return ServoReading.from_status(status)

    def write(self, servo_id: int, address: int, data: bytes) -> None:
        """WRITE raw bytes; waits for the status only when the servo sends one (SRL 2)."""
        ct.check_block(address, len(data))
        self.transaction(build_write(servo_id, address, data))
        if address <= _SRL_ADDRESS < address + len(data):
            self._note_srl(servo_id, data[_SRL_ADDRESS - address])

    def write_items(self, servo_id: int, values: Mapping[str, int]) -> None:
        """WRITE validated items forming one contiguous block, e.g.
        ``{"goal_position": 512, "moving_speed": 100}``."""
        self.write(servo_id, *ct.encode_items(values))

    def reg_write(self, servo_id: int, address: int, data: bytes) -> None:
        """REG_WRITE: stage a write for the next ACTION."""
        ct.check_block(address, len(data))
        self.transaction(build_reg_write(servo_id, address, data))

    def action(self, servo_id: int = BROADCAST_ID) -> None:
        """ACTION: execute staged writes (broadcast by default: no status)."""
        self.transaction(build_action(servo_id))

    def sync_write(self, address: int, data_by_id: Mapping[int, bytes]) -> None:
        """One broadcast SYNC_WRITE of an equal-length block per servo (never answered)."""
        packet = build_sync_write(address, data_by_id)
        ct.check_block(address, decode_packet(packet).params[1])
        self.transaction(packet)

    def sync_write_items(self, values_by_id: Mapping[int, Mapping[str, int]]) -> None:
        """SYNC_WRITE the same contiguous items to several servos, e.g.
        ``{1: {"goal_position": 512}, 2: {"goal_position": 300}}``."""
        blocks = {i: ct.encode_items(v) for i, v in values_by_id.items()}
        addresses = {address for address, _ in blocks.values()}
        if len(addresses) != 1:
            raise ValueRangeError(f"SYNC_WRITE items must start at one address for every servo;"
                                  f" got {sorted(addresses)}")
        self.sync_write(addresses.pop(), {i: data for i, (_, data) in blocks.items()})

    def torque_off(self, servo_ids: Iterable[int] = (), *, repeats: int = 2) -> dict[int, bool]:
        """:meth:`torque_off_checked`, as ``{id: confirmed off}``."""
        return {i: check.confirmed
                for i, check in self.torque_off_checked(servo_ids, repeats=repeats).items()}

    def torque_off_checked(self, servo_ids: Iterable[int] = (), *,
                           repeats: int = 2) -> dict[int, TorqueOff]:
        """Safe shutdown: turn torque off on every servo, even right after a failed or
        interrupted transaction, and say per servo whether it is confirmed.

        Flushes stale input, sends the broadcast ``WRITE(24, 0)`` (one packet, no status)
        ``repeats`` times, then reads Torque Enable back from each of ``servo_ids``. A status
        that carries error bits (an overloaded or overheating servo) still holds the byte read,
        so it confirms (the bits are named in ``why``). Never raises a :class:`DynamixelError`:
        a servo that does not answer, answers corrupted, or sits behind a failed port
        (:class:`PortError`) is reported NOT confirmed with the reason.
        """
        address = ct.item("torque_enable").address
        packet = build_write(BROADCAST_ID, address, b"\x00")
        for _ in range(repeats):
            try:
                self._send(packet)
            except DynamixelError as exc:  # a bad echo or a dead port must not stop the rest
                log.warning("torque-off broadcast: %s", exc)
        checks = {}
        for servo_id in servo_ids:
            note = ""
            try:
                status = self.transaction(build_read(servo_id, address, 1))
            except ServoError as exc:
                if exc.flags & ErrorFlag.CHECKSUM or not exc.status.params:
                    checks[servo_id] = TorqueOff(False, str(exc))
                    continue
                status, note = exc.status, f"servo reports {'|'.join(exc.names)}"
            except DynamixelError as exc:
                checks[servo_id] = TorqueOff(False, str(exc))
                continue
            value = status.params[0]
            checks[servo_id] = (TorqueOff(True, note) if value == 0 else
                                TorqueOff(False, f"Torque Enable reads {value}"
                                          + (f"; {note}" if note else "")))
        for servo_id, check in checks.items():
            if not check.confirmed:
                log.info("servo %d: %s", servo_id, check)
        return checks

    def _note_srl(self, servo_id: int, level: int) -> None:
        if servo_id == BROADCAST_ID:
            self._default_srl, self._srl = level, {}
        else:
            self._srl[servo_id] = level


def open_serial(port: str, baudrate: int = 1_000_000, *, exclusive: bool = True,
                low_latency: bool = True):
    """Open a real serial port (e.g. a U2D2 at ``/dev/ttyUSB0``) for :class:`ServoBus`.

    ``exclusive`` takes an flock so a second process cannot interleave packets. With
    ``low_latency`` pyserial sets ASYNC_LOW_LATENCY, which makes Linux ftdi_sio use a 1 ms
    latency timer instead of 16 ms; ports that refuse it (a pty, non-FTDI adapters, other OSes)
    are left as they are and logged. Set ``/sys/bus/usb-serial/devices/ttyUSB0/latency_timer``
    to 1 for a persistent setting (``reference/dynamixel.md`` §3.3).
    """
    import serial

    ser = serial.Serial(port, baudrate=baudrate, timeout=0.035, exclusive=exclusive)
    if low_latency:
        try:
            ser.set_low_latency_mode(True)
        except (AttributeError, ValueError, OSError) as exc:
            log.info("low-latency mode not available on %s: %s", port, exc)
    return ser
