"""Property-based tests (hypothesis) of the Protocol 1.0 codec and the virtual AX-12A bus.

The codec: encode -> decode round trips, arbitrary bytes raise only the codec's typed errors,
builders refuse bad arguments with ValueRangeError. The bus: arbitrary byte streams never
raise and every reply is a valid status packet; it resynchronises on the next header; a
stream split at any byte boundaries gives the same replies and tables as the whole; every
instruction, every address and length of the 50-byte table, read-only, reserved and EEPROM
bytes, the Status Return Level. Everything runs on one instant (no timing, no faults).
"""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware import protocol as p
from jaxuvms.hardware.virtual import VirtualBus

IDS = (1, 2, 3, 4)
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
BUS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

ids = st.integers(0, p.MAX_ID)
params = st.binary(max_size=p.MAX_PACKET_SIZE - p.MIN_PACKET_SIZE)
packets = st.builds(p.Packet, st.integers(0, p.BROADCAST_ID), st.integers(0, 0xFF), params)


def feed(bus, data):
    """Replies (status packets) to ``data`` fed at one instant."""
    return [reply for _, reply in bus.feed(data, 0.0)]


def answer(bus, packet):
    """The one status packet that answers ``packet``, parsed against it."""
    (reply,) = feed(bus, packet)
    return p.parse_status(reply, packet)


# --- the codec ---------------------------------------------------------------------------------


@FAST
@given(packets)
def test_encode_decode_round_trip(packet):
    data = packet.encode()
    assert len(data) == len(packet.params) + p.MIN_PACKET_SIZE and data[3] == len(data) - 4
    assert p.decode_packet(data) == packet


@FAST
@given(st.binary(max_size=300))
def test_decode_of_arbitrary_bytes_raises_only_typed_errors(data):
    try:
        packet = p.decode_packet(data)
    except (p.LengthError, p.HeaderError, p.ChecksumError):
        return
    assert packet.encode() == data


@FAST
@given(packets, st.integers(0, p.MAX_PACKET_SIZE - 1), st.integers(1, 255))
def test_any_corrupted_byte_is_detected(packet, position, flip):
    """One changed byte anywhere (header, ID, LEN, code, data, checksum) never decodes to a
    packet silently: decoding raises, or gives a packet that encodes to the changed bytes."""
    data = bytearray(packet.encode())
    position %= len(data)
    data[position] ^= flip
    try:
        decoded = p.decode_packet(bytes(data))
    except p.ProtocolError:
        return
    assert decoded.encode() == bytes(data) and decoded != packet


requests = st.one_of(
    st.builds(p.build_ping, ids),
    st.builds(p.build_read, ids, st.integers(0, 255), st.integers(1, 244)),
    st.builds(p.build_write, st.integers(0, p.BROADCAST_ID), st.integers(0, 255),
              st.binary(min_size=1, max_size=20)),
    st.builds(p.build_reg_write, ids, st.integers(0, 255), st.binary(min_size=1, max_size=20)),
    st.builds(p.build_action, st.integers(0, p.BROADCAST_ID)),
    st.builds(p.build_reset, ids),
)


@FAST
@given(requests, st.binary(max_size=260))
def test_status_parsing_of_arbitrary_bytes_raises_only_protocol_errors(request, data):
    try:
        status = p.parse_status(data, request)
    except p.ProtocolError:
        return
    assert status.encode() == data and status.servo_id == request[2]


@FAST
@given(requests, st.integers(0, 0x7F), st.binary(max_size=244))
def test_status_round_trip_against_its_request(request, error, data):
    """A status from the addressed ID, bit 7 clear and the data count the request implies
    parses to itself; any other data count is a LengthError (unless error bits are set and
    there is no data at all)."""
    wanted = request[6] if request[4] == p.Instruction.READ else 0
    status = p.Status(request[2], p.ErrorFlag(error), data)
    if len(data) == wanted or (error and not data):
        assert p.parse_status(status.encode(), request) == status
    else:
        with pytest.raises((p.LengthError, p.EchoError)):
            p.parse_status(status.encode(), request)


@FAST
@given(st.integers(-5, 300), st.integers(-5, 300), st.integers(-5, 300))
def test_builders_refuse_bad_arguments_with_value_range_errors(servo_id, address, length):
    try:
        packet = p.build_read(servo_id, address, length)
    except p.ValueRangeError as exc:
        assert not (0 <= servo_id <= p.MAX_ID and 0 <= address <= 255 and 1 <= length <= 244)
        assert str(exc)
    else:
        assert p.decode_packet(packet) == p.Packet(servo_id, p.Instruction.READ,
                                                   bytes((address, length)))


@FAST
@given(st.integers(0, 255), st.dictionaries(ids, st.binary(min_size=2, max_size=2), min_size=1,
                                            max_size=20))
def test_sync_write_layout(address, blocks):
    packet = p.decode_packet(p.build_sync_write(address, blocks))
    assert (packet.servo_id, packet.code) == (p.BROADCAST_ID, p.Instruction.SYNC_WRITE)
    assert packet.params == bytes((address, 2)) + b"".join(bytes((i,)) + d
                                                           for i, d in blocks.items())


# --- the bus's stream parser -------------------------------------------------------------------


@BUS
@given(st.lists(st.one_of(st.binary(max_size=80), packets.map(p.Packet.encode)), max_size=8))
def test_arbitrary_streams_never_raise_and_replies_are_valid_status_packets(chunks):
    """Garbage, and well-framed packets of any ID, code and parameters (unknown instructions,
    READ/WRITE/SYNC_WRITE with malformed parameters, ID and baud changes) mixed."""
    bus = VirtualBus(IDS)
    for chunk in chunks:
        for reply in feed(bus, chunk):
            status = p.decode_packet(reply)
            assert status.servo_id <= p.MAX_ID and not status.code & 0x80
    assert len(bus._rx) < 260  # at most one unfinished packet is kept


no_header = st.binary(max_size=60).filter(lambda b: b"\xff\xff" not in b)


@BUS
@given(no_header, st.sampled_from(IDS))
def test_resynchronises_on_the_next_header_after_garbage(garbage, servo_id):
    bus = VirtualBus(IDS)
    assert feed(bus, garbage) == []
    status = answer(bus, p.build_ping(servo_id))
    assert status == p.Status(servo_id, p.ErrorFlag(0))


KEEPS_IT_ON_THE_BUS = {3, 4, 16}  # ID, Baud Rate, Status Return Level


def _stays_on_the_bus(write):
    """The WRITE leaves ID, Baud Rate and Status Return Level alone (so later packets reach
    and are answered by the same servo)."""
    address, size = write[5], write[3] - 3
    return not KEEPS_IT_ON_THE_BUS & set(range(address, address + size))


instruction_packets = st.one_of(
    st.builds(p.build_ping, st.sampled_from(IDS)),
    st.builds(p.build_read, st.sampled_from(IDS), st.integers(0, 60), st.integers(1, 60)),
    st.builds(p.build_write, st.sampled_from(IDS + (p.BROADCAST_ID,)), st.integers(0, 55),
              st.binary(min_size=1, max_size=6)).filter(_stays_on_the_bus),
    st.builds(p.build_reg_write, st.sampled_from(IDS), st.integers(24, 49),
              st.binary(min_size=1, max_size=2)),
    st.builds(p.build_action, st.sampled_from(IDS + (p.BROADCAST_ID,))),
    st.builds(p.build_sync_write, st.integers(24, 35),
              st.dictionaries(st.sampled_from(IDS), st.binary(min_size=2, max_size=2),
                              min_size=1)),
)


@BUS
@given(st.lists(instruction_packets, min_size=1, max_size=10), st.data())
def test_split_at_any_boundaries_gives_the_same_replies_and_tables(stream, data):
    whole = b"".join(stream)
    cuts = sorted(data.draw(st.sets(st.integers(1, len(whole) - 1), max_size=len(whole) - 1)
                            if len(whole) > 1 else st.just(set())))
    pieces = [whole[a:b] for a, b in zip([0, *cuts], [*cuts, len(whole)])]
    one, split = VirtualBus(IDS), VirtualBus(IDS)
    expected = feed(one, whole)
    assert [r for piece in pieces for r in feed(split, piece)] == expected
    assert [bytes(s.table) for s in split.servos] == [bytes(s.table) for s in one.servos]
    answered = [x for x in stream if p.decode_packet(x).servo_id != p.BROADCAST_ID
                and p.decode_packet(x).code != p.Instruction.SYNC_WRITE]
    assert len(expected) == len(answered)  # Status Return Level 2: every unicast answered


@BUS
@given(instruction_packets, st.integers(1, 255))
def test_a_wrong_checksum_is_answered_with_the_checksum_bit_and_changes_nothing(packet, off):
    bad = packet[:-1] + bytes(((packet[-1] + off) % 256,))
    bus = VirtualBus(IDS)
    tables = [bytes(s.table) for s in bus.servos]
    replies = feed(bus, bad)
    target, code = bad[2], bad[4]
    if target == p.BROADCAST_ID or code == p.Instruction.SYNC_WRITE:
        assert replies == []
    else:
        assert [p.decode_packet(r) for r in replies] == [p.Packet(target, p.ErrorFlag.CHECKSUM)]
    assert [bytes(s.table) for s in bus.servos] == tables


def test_every_byte_boundary_of_one_packet():
    packet = p.build_read(3, 30, 6)
    for cut in range(1, len(packet)):
        bus = VirtualBus(IDS)
        assert feed(bus, packet[:cut]) == []
        (reply,) = feed(bus, packet[cut:])
        assert p.parse_status(reply, packet).params == bytes(bus.servo(3).table[30:36])


# --- every instruction, address and length -----------------------------------------------------


@BUS
@given(st.integers(0, 255), st.integers(0, 255))
def test_read_any_address_and_length(address, length):
    bus = VirtualBus(IDS)
    packet = p.Packet(2, p.Instruction.READ, bytes((address, length))).encode()
    (reply,) = feed(bus, packet)
    status = p.decode_packet(reply)
    if length == 0 or address + length > ct.TABLE_SIZE:
        assert (status.code, status.params) == (p.ErrorFlag.RANGE, b"")
    else:
        assert (status.code, status.params) == (0, bytes(bus.servo(2).table[address:
                                                                            address + length]))


READ_ONLY = {a for it in ct.ITEMS if not it.writable for a in it.addresses}
EEPROM = {a for it in ct.ITEMS if it.area == "EEPROM" for a in it.addresses}


@BUS
@given(st.integers(0, 60), st.binary(min_size=1, max_size=12), st.booleans(), st.booleans())
def test_write_any_address_is_all_or_nothing_with_the_range_bit(address, data, torque, lock):
    """A WRITE is applied whole, or refused whole with the RANGE bit; read-only and reserved
    bytes, bytes past 49, and EEPROM with torque on or Lock set are never written; the other
    bits are the servo's conditions after the write (an angle limit moved past the goal)."""
    bus = VirtualBus(IDS)
    servo = bus.servo(1)
    servo.set("torque_enable", int(torque))
    servo.set("lock", int(lock))
    before = bytes(servo.table)
    status = answer(bus, p.build_write(1, address, data))
    touched = set(range(address, address + len(data)))
    forbidden = (max(touched) >= ct.TABLE_SIZE or touched & READ_ONLY
                 or touched & ct.RESERVED_ADDRESSES or (touched & EEPROM and (torque or lock)))
    assert status.error & ~p.ErrorFlag.RANGE == servo.conditions()  # e.g. ANGLE_LIMIT
    if status.error & p.ErrorFlag.RANGE:
        assert bytes(servo.table) == before
    else:
        assert not forbidden
        assert bytes(servo.table[address:address + len(data)]) == data
        untouched = [a for a in range(ct.TABLE_SIZE) if a not in touched]
        assert all(servo.table[a] == before[a] for a in untouched)
    if forbidden:
        assert status.error & p.ErrorFlag.RANGE


@BUS
@given(st.integers(0, 2), st.sampled_from(list(p.Instruction)), st.sampled_from(IDS + (254,)))
def test_status_return_level_decides_which_instructions_are_answered(level, instruction,
                                                                     target):
    """Level 0: PING only; 1: PING and READ; 2: everything; broadcast and SYNC_WRITE: never."""
    bus = VirtualBus(IDS)
    for servo in bus.servos:
        servo.set("status_return_level", level)
    parameters = {p.Instruction.READ: bytes((24, 1)), p.Instruction.WRITE: bytes((25, 1)),
                  p.Instruction.REG_WRITE: bytes((25, 1)),
                  p.Instruction.SYNC_WRITE: bytes((25, 1, 1, 1))}.get(instruction, b"")
    replies = feed(bus, p.Packet(target, instruction, parameters).encode())
    answered = {0: {p.Instruction.PING}, 1: {p.Instruction.PING, p.Instruction.READ},
                2: set(p.Instruction) - {p.Instruction.SYNC_WRITE}}[level]
    if target == p.BROADCAST_ID or instruction not in answered:
        assert replies == []
    else:
        assert [p.decode_packet(r).servo_id for r in replies] == [target]


@BUS
@given(st.integers(0, 0xFF).filter(lambda c: c not in set(p.Instruction)), params)
def test_undefined_instructions_get_the_instruction_bit(code, parameters):
    bus = VirtualBus(IDS)
    packet = p.Packet(4, code, parameters[:20]).encode()
    (reply,) = feed(bus, packet)
    assert p.decode_packet(reply) == p.Packet(4, p.ErrorFlag.INSTRUCTION)


@BUS
@given(st.sampled_from(IDS), st.integers(0, ct.POSITION_MAX))
def test_reg_write_waits_for_action_and_a_second_action_is_refused(servo_id, goal):
    bus = VirtualBus(IDS)
    servo = bus.servo(servo_id)
    before = servo.get("goal_position")
    assert not answer(bus, p.build_reg_write(servo_id, 30, goal.to_bytes(2, "little"))).error
    assert (servo.get("goal_position"), servo.get("registered")) == (before, 1)
    assert not answer(bus, p.build_action(servo_id)).error
    assert (servo.get("goal_position"), servo.get("registered")) == (goal, 0)
    assert answer(bus, p.build_action(servo_id)).error == p.ErrorFlag.INSTRUCTION


@BUS
@given(st.sampled_from(IDS), st.lists(st.tuples(st.integers(0, 55),
                                                st.binary(min_size=1, max_size=4)), max_size=4))
def test_reset_restores_the_factory_table_whatever_was_written(servo_id, writes):
    """After any WRITEs (but to the bytes that decide whether the RESET reaches and is
    answered), RESET gives the factory table with ID 1, answered without error."""
    bus = VirtualBus(IDS)
    factory = bytes(VirtualBus((1,)).servo(1).table)
    servo = bus.servo(servo_id)
    for address, data in writes:
        write = p.build_write(servo_id, address, data)
        if _stays_on_the_bus(write):
            feed(bus, write)
    assert not answer(bus, p.build_reset(servo_id)).error
    assert bytes(servo.table) == factory


@BUS
@given(st.integers(0, 55), st.integers(1, 4),
       st.dictionaries(st.integers(0, 6), st.binary(min_size=4, max_size=4), min_size=1))
def test_sync_write_applies_each_block_as_a_write_would(address, length, blocks):
    """Each listed servo's block is applied exactly when a WRITE of it would be; unlisted
    servos and unknown IDs change nothing; nothing is answered."""
    blocks = {i: d[:length] for i, d in blocks.items()}
    bus, reference = VirtualBus(IDS), VirtualBus(IDS)
    assert feed(bus, p.build_sync_write(address, blocks)) == []
    for servo, twin in zip(bus.servos, reference.servos):
        if twin.servo_id in blocks:
            twin.write(address, blocks[twin.servo_id])
        assert bytes(servo.table) == bytes(twin.table)


# --- the control table's conversions -----------------------------------------------------------


@FAST
@given(st.integers(-ct.MAGNITUDE_MAX, ct.MAGNITUDE_MAX))
def test_sign_magnitude_round_trip(value):
    raw = ct.encode_direction(value)
    assert 0 <= raw <= 2047 and ct.decode_direction(raw) == value
    assert bool(raw & ct.DIRECTION_BIT) == (value < 0)


@FAST
@given(st.integers(0, ct.POSITION_MAX), st.integers(0, ct.POSITION_MAX))
def test_position_round_trip_for_any_zero(counts, zero):
    assert ct.rad_to_position(ct.position_to_rad(counts, zero), zero) == counts
    assert ct.deg_to_position(ct.position_to_deg(counts, zero), zero) == counts


CONVERSIONS = [ct.rad_to_position, ct.deg_to_position, ct.rad_s_to_speed, ct.nm_to_torque_limit,
               ct.volts_to_voltage, ct.celsius_to_temperature, ct.s_to_return_delay,
               ct.bps_to_baud_rate]


@FAST
@given(st.sampled_from(CONVERSIONS), st.floats(allow_nan=True, allow_infinity=True))
def test_unit_to_register_conversions_give_a_register_or_a_value_range_error(convert, value):
    """Any float, nan and inf included: a register value, or ValueRangeError naming the range
    (nan, inf and 1e306 raised ValueError / OverflowError from round(); inf bps gave 0)."""
    try:
        raw = convert(value)
    except ct.ValueRangeError as exc:
        assert "allowed" in str(exc)
    else:
        assert isinstance(raw, int) and 0 <= raw <= 2047


@FAST
@given(st.integers(0, 254))
def test_every_baud_rate_register_value_round_trips(raw):
    assert ct.bps_to_baud_rate(ct.baud_rate_to_bps(raw)) == raw


@FAST
@given(st.data())
def test_adjacent_items_encode_into_one_block_and_decode_back(data):
    writable = [it for it in ct.ITEMS if it.writable]
    first = data.draw(st.integers(0, len(writable) - 1))
    run = [writable[first]]
    for it in writable[first + 1:]:
        if it.address != run[-1].address + run[-1].size or not data.draw(st.booleans()):
            break
        run.append(it)
    values = {it.name: data.draw(st.integers(it.minimum, it.maximum)) for it in run}
    address, block = ct.encode_items(values)
    assert address == run[0].address and len(block) == sum(it.size for it in run)
    assert ct.decode_block(address, block) == values
