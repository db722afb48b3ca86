"""The virtual AX-12A bus through ServoBus: protocol semantics, motion, timing, faults, pty.

Everything but the pty tests runs on VirtualPort's virtual clock: no sleeping.
"""

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware import protocol as p
from jaxuvms.hardware.bus import ServoBus, ServoReading, open_serial
from jaxuvms.hardware.virtual import (Faults, FirstOrderServoPlant, PtyServer, ServoCommand,
                                      ServoState, Timing, VirtualBus, VirtualPort)

IDS = (1, 2, 3, 4)


@dataclass
class Rig:
    vbus: VirtualBus
    port: VirtualPort
    bus: ServoBus


def make_rig(ids=IDS, *, timeout_s=0.005, retries=1, echo=False, **bus_kwargs):
    vbus = VirtualBus(ids, timing=Timing(usb_latency_s=1e-3), **bus_kwargs)
    port = VirtualPort(vbus, echo=echo)
    return Rig(vbus, port, ServoBus(port, timeout_s=timeout_s, retries=retries, echo=echo,
                                    clock=port.clock))


@pytest.fixture
def rig():
    return make_rig()


# --- control table and instruction semantics ---------------------------------------------------


def test_factory_defaults_read_back(rig):
    table = ct.decode_block(0, rig.bus.read(1, 0, ct.TABLE_SIZE))
    expected = {it.name: it.default for it in ct.ITEMS if it.default is not None}
    assert {k: table[k] for k in expected} == expected
    assert table["goal_position"] == table["present_position"] == 512
    assert table["torque_limit"] == table["max_torque"] == 1023
    assert table["present_voltage"] == 120 and table["present_temperature"] == 32
    assert rig.bus.ping(3).error == 0


def test_read_state_is_one_contiguous_read_per_servo(rig):
    for servo_id in IDS:
        rig.bus.read_state(servo_id)
    assert bytes(rig.port.written) == b"".join(p.build_read(i, 36, 6) for i in IDS)
    reading = rig.bus.read_state(2, telemetry=True)
    assert reading == ServoReading(2, 512, 0, 0, 120, 32)


def test_status_return_level_decides_who_answers(rig):
    rig.bus.write_items(1, {"status_return_level": 0})
    assert rig.bus.ping(1).error == 0  # PING is always answered
    with pytest.raises(p.ServoTimeoutError, match="no status packet for READ"):
        rig.bus.read(1, 36, 2)
    rig.bus.write_items(2, {"status_return_level": 1})
    before = rig.bus.stats.timeouts
    rig.bus.write_items(2, {"goal_position": 600})  # SRL 1: no status, and the bus knows it
    assert rig.bus.read_items(2, "goal_position") == {"goal_position": 600}
    assert rig.bus.stats.timeouts == before


def test_broadcast_write_is_applied_by_all_and_never_answered(rig):
    rig.port.write(p.build_write(p.BROADCAST_ID, 24, b"\x01"))
    rig.port.advance(0.01)
    assert rig.port.in_waiting == 0
    assert [rig.vbus.servo(i).get("torque_enable") for i in IDS] == [1, 1, 1, 1]
    rig.port.write(p.Packet(p.BROADCAST_ID, p.Instruction.PING).encode())
    rig.port.advance(0.01)
    assert rig.port.in_waiting == 0  # broadcast PING: no reply either


def test_sync_write_golden_packet_sets_each_servo_and_ignores_unknown_ids(rig):
    rig.bus.sync_write_items({i: {"goal_position": g}
                              for i, g in zip(IDS, (512, 300, 700, 1023))})
    assert rig.port.written == bytes.fromhex(
        "FF FF FE 10 83 1E 02 01 00 02 02 2C 01 03 BC 02 04 FF 03 55")
    assert [rig.vbus.servo(i).get("goal_position") for i in IDS] == [512, 300, 700, 1023]
    assert rig.port.in_waiting == 0 and rig.bus.stats.transactions == 0
    rig.bus.sync_write(30, {9: b"\x05\x00", 2: b"\x06\x00"})  # no servo 9 on the bus
    assert [rig.vbus.servo(i).get("goal_position") for i in IDS] == [512, 6, 700, 1023]
    # a SYNC_WRITE whose blocks do not divide evenly is ignored as a whole
    rig.port.write(p.Packet(p.BROADCAST_ID, p.Instruction.SYNC_WRITE,
                            bytes([30, 2, 1, 0, 1, 2, 0])).encode())
    assert rig.vbus.servo(1).get("goal_position") == 512


def test_reg_write_waits_for_action(rig):
    rig.bus.reg_write(2, 30, (700).to_bytes(2, "little"))
    assert rig.bus.read_items(2, "goal_position", "registered") == {"goal_position": 512,
                                                                     "registered": 1}
    rig.bus.action()
    assert rig.bus.read_items(2, "goal_position", "registered") == {"goal_position": 700,
                                                                     "registered": 0}
    with pytest.raises(p.ServoError) as info:
        rig.bus.action(2)  # nothing registered
    assert info.value.names == ("INSTRUCTION",)


def test_id_change_and_factory_reset():
    rig = make_rig(ids=(5,))
    rig.bus.write_items(5, {"id": 7})
    assert rig.bus.ping(7).servo_id == 7
    with pytest.raises(p.ServoTimeoutError):
        rig.bus.ping(5)
    rig.bus.write_items(7, {"return_delay_time": 0})
    assert rig.bus.transaction(p.build_reset(7)).servo_id == 7  # answered with the old ID
    assert rig.bus.read_items(1, "id", "return_delay_time") == {"id": 1, "return_delay_time": 250}


@pytest.mark.parametrize("packet", [
    p.build_write(1, 30, (1100).to_bytes(2, "little")),  # goal above 1023
    p.build_write(1, 36, b"\x00\x00"),  # read-only Present Position
    p.build_write(1, 10, b"\x00"),  # reserved byte
    p.build_write(1, 48, b"\x10\x00"),  # punch below 0x20
    p.build_write(1, 32, (1500).to_bytes(2, "little")),  # moving speed > 1023 in joint mode
    p.build_read(1, 45, 10),  # past address 49
])
def test_out_of_range_instructions_get_the_range_bit(rig, packet):
    before = bytes(rig.vbus.servo(1).table)
    with pytest.raises(p.ServoError) as info:
        rig.bus.transaction(packet)
    assert info.value.names == ("RANGE",)
    assert bytes(rig.vbus.servo(1).table) == before


def test_eeprom_is_writable_only_with_torque_off_and_unlocked(rig):
    rig.bus.write_items(1, {"torque_enable": 1})
    with pytest.raises(p.ServoError, match="RANGE"):
        rig.bus.write_items(1, {"return_delay_time": 0})
    rig.bus.write_items(1, {"torque_enable": 0})
    rig.bus.write_items(1, {"return_delay_time": 0})
    rig.bus.write_items(1, {"lock": 1})
    with pytest.raises(p.ServoError, match="RANGE"):
        rig.bus.write_items(1, {"return_delay_time": 10})
    with pytest.raises(p.ServoError, match="RANGE"):
        rig.bus.write_items(1, {"lock": 0})  # only a power cycle unlocks
    assert rig.bus.read_items(1, "return_delay_time", "lock") == {"return_delay_time": 0,
                                                                  "lock": 1}


def test_wrong_checksum_is_answered_with_the_checksum_bit(rig):
    bad = bytearray(p.build_write(1, 30, b"\x00\x02"))
    bad[-1] ^= 0xFF
    rig.port.write(bad)
    status = p.parse_status(rig.port.read(6), p.build_write(1, 30, b"\x00\x02"))
    assert status.error == p.ErrorFlag.CHECKSUM
    quiet = make_rig(reply_to_bad_checksum=False)
    quiet.port.write(bad)
    assert quiet.port.read(6) == b""


def test_servo_resyncs_after_garbage_and_drops_packets_cut_by_a_long_gap(rig):
    rig.port.write(b"\x00\x13\xff" + p.build_ping(1))
    assert rig.port.read(6) == bytes.fromhex("FF FF 01 02 00 FC")
    rig.port.write(p.build_ping(2)[:3])
    rig.port.advance(0.2)  # > 100 ms inside a packet: the servo discards it
    rig.port.write(p.build_ping(2)[3:] + p.build_ping(3))
    assert rig.port.read(100) == p.Packet(3, 0).encode()


def test_servo_on_another_baud_rate_stops_answering(rig):
    rig.bus.write_items(4, {"baud_rate": 34})  # 57600 bps: answered at the old rate, then deaf
    with pytest.raises(p.ServoTimeoutError):
        rig.bus.ping(4)


# --- motion, limits, alarms ---------------------------------------------------------------------


def test_servo_moves_to_goal_within_compliance_margin_at_bounded_speed(rig):
    rig.bus.write_items(1, {"torque_enable": 1})
    rig.bus.write_items(1, {"goal_position": 800})
    rig.port.advance(0.05)
    moving = rig.bus.read_state(1)
    assert moving.speed == round(59 / 0.111)  # saturated at the no-load speed
    assert rig.bus.read_items(1, "moving")["moving"] == 1
    rig.port.advance(0.5)
    done = rig.bus.read_state(1)
    assert 800 - 1 <= done.position <= 800 and done.speed == 0 and done.load == 0
    # moving speed 100 (11.1 rpm = 25 counts/s) caps the speed; backwards is clockwise
    rig.bus.write_items(1, {"goal_position": 400, "moving_speed": 100})
    rig.port.advance(0.5)
    slow = rig.bus.read_state(1)
    assert slow.speed == -100 and slow.load < 0
    assert slow.position == pytest.approx(done.position - 0.5 * 100 * 0.666 / ct.DEG_PER_COUNT,
                                          abs=3)


def test_torque_off_servo_does_not_move(rig):
    rig.bus.write_items(2, {"goal_position": 900})
    rig.port.advance(0.5)
    assert rig.bus.read_state(2).position == 512


def test_goal_outside_angle_limits_flags_and_clamps(rig):
    rig.bus.write(1, 6, bytes.fromhex("C8 00 37 03"))  # limits 200..823 (golden write)
    rig.bus.write_items(1, {"torque_enable": 1})
    with pytest.raises(p.ServoError) as info:
        rig.bus.write_items(1, {"goal_position": 900})
    assert info.value.names == ("ANGLE_LIMIT",)
    rig.port.advance(1.0)
    with pytest.raises(p.ServoError) as info:
        rig.bus.read_state(1)  # the error persists until a valid goal is written
    assert ServoReading.from_status(info.value.status).position == 822  # 823 - margin 1
    rig.bus.write_items(1, {"goal_position": 700})
    assert rig.bus.read_state(1).error == 0


@pytest.mark.parametrize("flag", [p.ErrorFlag.OVERLOAD, p.ErrorFlag.OVERHEATING])
def test_forced_alarm_shuts_torque_down_until_cleared_and_rearmed(rig, flag):
    rig.bus.write_items(3, {"torque_enable": 1})
    rig.vbus.servo(3).forced_errors = flag
    with pytest.raises(p.ServoError) as info:
        rig.bus.write_items(3, {"torque_limit": 1023})  # re-arming does not stick
    assert info.value.names == (flag.name,)
    assert rig.vbus.servo(3).get("torque_limit") == 0
    rig.vbus.servo(3).forced_errors = p.ErrorFlag(0)
    rig.bus.write_items(3, {"goal_position": 700})
    rig.port.advance(0.3)
    assert rig.bus.read_state(3).position == 512  # still shut down
    rig.bus.write_items(3, {"torque_limit": 1023})
    rig.port.advance(0.5)
    assert 699 <= rig.bus.read_state(3).position <= 700


def test_real_overheating_and_voltage_conditions(rig):
    rig.vbus.servo(2).set("present_temperature", 75)
    rig.vbus.servo(4).set("present_voltage", 150)
    with pytest.raises(p.ServoError, match="OVERHEATING"):
        rig.bus.ping(2)
    with pytest.raises(p.ServoError, match="INPUT_VOLTAGE"):
        rig.bus.ping(4)
    assert rig.vbus.servo(2).get("torque_limit") == 0  # overheating is in Shutdown (36)
    assert rig.vbus.servo(4).get("torque_limit") == 1023  # voltage is not


def test_plant_interface_receives_commands_in_bus_order():
    class Recorder:
        def __init__(self):
            self.commands = []

        def initial_state(self, index):
            return ServoState(100.0 + index, 0.0, 0.0)

        def advance(self, dt, commands):
            self.commands.append(list(commands))
            return [ServoState(300.0, -12.4, 50.0) for _ in commands]

    plant = Recorder()
    vbus = VirtualBus((7, 3), plant=plant)
    port = VirtualPort(vbus)
    bus = ServoBus(port, clock=port.clock)
    assert bus.read_state(7).position == 100 and bus.read_state(3).position == 101
    vbus.servo(3).set("ccw_angle_limit", 823)
    vbus.servo(3).set("goal_position", 900)
    port.advance(0.0025)
    assert len(plant.commands) == 2  # whole 1 ms ticks only
    first, second = plant.commands[-1]
    assert (first.goal_position, second.goal_position) == (100, 823)  # clamped to the limit
    assert not first.torque_enabled and first.torque_limit == 1023 and first.punch == 32
    assert bus.read_state(7) == ServoReading(7, 300, -12, 50)


def test_first_order_plant_reaches_goal_in_finite_time_thanks_to_punch():
    plant = FirstOrderServoPlant([500.0])
    assert plant.initial_state(0) == ServoState(500.0, 0.0, 0.0)
    cmd = ServoCommand(
        goal_position=540, moving_speed=0, torque_limit=1023, torque_enabled=True,
        cw_margin=0, ccw_margin=0, cw_slope=32, ccw_slope=32, punch=32, wheel_mode=False)
    for _ in range(1000):
        (state,) = plant.advance(1e-3, [cmd])
    assert state.position == 540.0 and state.speed == 0.0


# --- timing ---------------------------------------------------------------------------------------


def test_read_round_trip_time_follows_the_timing_model(rig):
    t0 = rig.port.clock()
    rig.bus.read_state(1)  # 8 bytes out, 12 back, RDT 250, 1 ms USB latency
    assert rig.port.clock() - t0 == pytest.approx(8e-5 + 20e-6 + 500e-6 + 12e-5 + 1e-3)
    rig.bus.write_items(1, {"return_delay_time": 0})
    t0 = rig.port.clock()
    rig.bus.read_state(1)
    assert rig.port.clock() - t0 == pytest.approx(8e-5 + 20e-6 + 12e-5 + 1e-3)


def test_instant_bus_without_timing_model():
    vbus = VirtualBus(IDS)
    port = VirtualPort(vbus)
    bus = ServoBus(port, clock=port.clock)
    bus.read_state(1)
    bus.sync_write_items({i: {"goal_position": 600} for i in IDS})
    assert port.clock() == 0.0


# --- faults and the bus's error handling -----------------------------------------------------


def run_cycles(rig, n_cycles):
    rig.bus.write(p.BROADCAST_ID, 24, b"\x01")
    for k in range(n_cycles):
        for servo_id in IDS:
            rig.bus.read_state(servo_id)
        rig.bus.sync_write_items({i: {"goal_position": 400 + (k % 50) * 4} for i in IDS})


def test_bus_completes_hundreds_of_transactions_under_drops_and_corruption():
    rig = make_rig(retries=2, faults=Faults(drop=0.01, corrupt=0.01, seed=3))
    run_cycles(rig, 100)
    stats = rig.bus.stats
    assert stats.transactions == 400 and stats.failures == 0
    assert stats.timeouts > 0 and stats.checksum_errors + stats.protocol_errors > 0
    assert stats.retries == stats.timeouts + stats.checksum_errors + stats.protocol_errors
    again = make_rig(retries=2, faults=Faults(drop=0.01, corrupt=0.01, seed=3))
    run_cycles(again, 100)
    assert again.bus.stats == stats and again.port.clock() == rig.port.clock()  # deterministic


def test_silent_servo_times_out_after_bounded_retries(rig):
    rig.vbus.servo(3).silent = True
    t0, sent = rig.port.clock(), rig.bus.stats.packets_sent
    with pytest.raises(p.ServoTimeoutError, match=r"servo 3: no status packet for READ within "
                                                  r"5\.0 ms \(gave up after 2 attempts\)"):
        rig.bus.read_state(3)
    assert rig.bus.stats.packets_sent - sent == 2 and rig.bus.stats.failures == 1
    assert rig.port.clock() - t0 == pytest.approx(2 * 0.005)  # the timeout starts at write()
    assert rig.bus.read_state(2).position == 512  # the others still answer


def test_late_replies_are_retried_and_never_mistaken_for_another_servos():
    rig = make_rig(retries=3, faults=Faults(delay=0.1, delay_s=0.02, seed=1),
                   plant=FirstOrderServoPlant([100.0, 200.0, 300.0, 400.0]))
    for k in range(200):
        servo_id = IDS[k % 4]
        assert rig.bus.read_state(servo_id).position == 100 * servo_id
    stats = rig.bus.stats
    assert stats.timeouts > 0 and stats.stale_replies > 0 and stats.failures == 0


class ScriptedPort:
    """Answers every write with the next scripted byte string."""

    def __init__(self, replies):
        self.replies = list(replies)
        self.buffer = bytearray()
        self.timeout = None

    def write(self, data):
        self.buffer += self.replies.pop(0)
        return len(data)

    def read(self, size=1):
        out = bytes(self.buffer[:size])
        del self.buffer[:size]
        return out

    def reset_input_buffer(self):
        self.buffer.clear()

    def close(self):
        pass


def test_reply_from_the_wrong_id_is_never_taken_for_the_answer():
    wrong = p.Packet(2, 0, b"\x00\x02").encode()
    good = p.Packet(1, 0, b"\x00\x03").encode()
    bus = ServoBus(ScriptedPort([wrong + good]))
    assert bus.read(1, 36, 2) == b"\x00\x03" and bus.stats.stale_replies == 1
    bus = ServoBus(ScriptedPort([wrong, wrong]))
    with pytest.raises(p.ServoTimeoutError, match="gave up after 2 attempts"):
        bus.read(1, 36, 2)
    assert bus.stats.stale_replies == 2


def test_garbage_before_the_status_is_skipped_and_truncation_detected():
    good = p.Packet(1, 0, b"\x00\x02").encode()
    bus = ServoBus(ScriptedPort([b"\x00\xff\x13\xff" + good]))
    assert bus.read(1, 36, 2) == b"\x00\x02" and bus.stats.discarded_bytes == 4
    bus = ServoBus(ScriptedPort([good[:5], good[:5]]))
    with pytest.raises(p.ProtocolError, match="truncated, got 5 of 8 bytes"):
        bus.read(1, 36, 2)


def test_echoing_adapter_is_handled_when_declared_and_rejected_when_not():
    rig = make_rig(echo=True)
    assert rig.bus.read_state(1).position == 512
    rig.bus.write_items(1, {"goal_position": 600})
    rig.vbus.servo(2).silent = True
    with pytest.raises(p.ServoTimeoutError):  # only the echo comes back: a timeout, not garbage
        rig.bus.ping(2)
    assert rig.bus.stats.echoes == 4 and rig.bus.stats.protocol_errors == 0
    undeclared = ServoBus(VirtualPort(rig.vbus, echo=True), retries=0)
    with pytest.raises(p.EchoError, match="does the adapter echo"):
        undeclared.read_state(1)
    with pytest.raises(p.ProtocolError, match="does not match the packet sent"):
        ServoBus(VirtualPort(rig.vbus), echo=True).ping(1)  # declared, but nothing echoes


def test_corrupted_instruction_is_retried_on_the_servo_checksum_bit():
    good = p.Packet(1, 0, b"\x00\x02").encode()
    bus = ServoBus(ScriptedPort([p.Packet(1, p.ErrorFlag.CHECKSUM).encode(), good]))
    assert bus.read(1, 36, 2) == b"\x00\x02" and bus.stats.servo_checksum_errors == 1


def test_torque_off_works_after_an_interrupted_transaction(rig):
    rig.bus.write(p.BROADCAST_ID, 24, b"\x01")

    class Interrupting:
        def __init__(self, port):
            self.port, self.timeout = port, None

        def __getattr__(self, name):
            return getattr(self.port, name)

        def read(self, size=1):
            raise KeyboardInterrupt  # Ctrl-C while waiting for a status

    rig.bus.port = Interrupting(rig.port)
    with pytest.raises(KeyboardInterrupt):
        rig.bus.read_state(1)
    rig.bus.port = rig.port  # the reply to the interrupted READ is still in the input buffer
    assert rig.port.in_waiting > 0 or rig.port._in_flight
    assert rig.bus.torque_off(IDS) == {1: True, 2: True, 3: True, 4: True}
    assert [rig.vbus.servo(i).get("torque_enable") for i in IDS] == [0, 0, 0, 0]
    rig.vbus.servo(4).silent = True
    assert rig.bus.torque_off(IDS)[4] is False


def test_bus_rejects_bad_arguments(rig):
    with pytest.raises(p.ValueRangeError, match=r"length at address 40 = 20 .* 1\.\.10 bytes"):
        rig.bus.read(1, 40, 20)
    with pytest.raises(p.ValueRangeError, match="goal_position = 2000"):
        rig.bus.write_items(1, {"goal_position": 2000})
    with pytest.raises(p.ValueRangeError, match="must start at one address"):
        rig.bus.sync_write_items({1: {"goal_position": 1}, 2: {"moving_speed": 1}})
    with pytest.raises(p.ValueRangeError, match="timeout_s"):
        ServoBus(rig.port, timeout_s=0)
    with pytest.raises(p.ValueRangeError, match="fault probability drop = 2"):
        Faults(drop=2)


# --- pseudo-terminal front end ----------------------------------------------------------------

needs_pty = pytest.mark.skipif(not hasattr(os, "openpty") or sys.platform == "win32",
                               reason="needs os.openpty and termios")


@needs_pty
def test_servo_bus_over_pyserial_on_the_pty():
    with PtyServer(VirtualBus(IDS)) as server:
        with ServoBus(open_serial(server.port_name), timeout_s=0.5) as bus:
            assert [bus.ping(i).servo_id for i in IDS] == list(IDS)
            bus.write(p.BROADCAST_ID, 24, b"\x01")
            bus.sync_write_items({i: {"goal_position": 520} for i in IDS})
            assert bus.read_items(3, "goal_position", "torque_enable") == {
                "goal_position": 520, "torque_enable": 1}
            assert bus.torque_off(IDS) == dict.fromkeys(IDS, True)
            assert bus.stats.timeouts == 0
        assert server.serving


@needs_pty
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_emulator_prints_port_first_and_stops_on_ctrl_c(signum):
    """Started with SIGINT ignored, as a shell starts a background job: the emulator's own
    handlers still stop it cleanly on Ctrl-C (SIGINT) and on SIGTERM."""
    code = ("import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "  # as inherited
            "from jaxuvms.hardware.emulate import run_emulator; run_emulator()")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/")
        with ServoBus(open_serial(path), timeout_s=0.5) as bus:
            assert [bus.read_items(i, "model_number")["model_number"] for i in IDS] == [12] * 4
        proc.send_signal(signum)
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
        proc.stdout.close()


def _emulate_parser():
    import argparse

    from jaxuvms.hardware.emulate import add_emulate_parser

    parser = argparse.ArgumentParser(prog="jaxuvms")
    add_emulate_parser(parser.add_subparsers(dest="command"))
    return parser


def test_emulate_parser_options():
    from jaxuvms.hardware.emulate import cmd_emulate

    args = _emulate_parser().parse_args(["emulate", "--drop", "0.01", "--timing", "--baudrate",
                                         "57600", "--usb-latency-ms", "0"])
    assert (args.servos, args.baudrate, args.drop, args.timing) == (4, 57600, 0.01, True)
    assert args.usb_latency_ms == 0.0 and args.func is cmd_emulate


@pytest.mark.parametrize("option, value, allowed", [
    ("--drop", "2", "must be in [0, 1], got 2"),
    ("--corrupt", "-0.1", "must be in [0, 1], got -0.1"),
    ("--delay", "nan", "must be a number in [0, 1], got nan"),
    ("--baudrate", "0", "must be in [7843, 2000000] bps, got 0"),
    ("--baudrate", "1e6", "must be an integer in [7843, 2000000] bps, got '1e6'"),
    ("--baudrate", "1500000", "cannot be set: the nearest register value 0 gives 2000000 bps"),
    ("--usb-latency-ms", "-1", "must be in [0, 1000] ms, got -1"),
    ("--usb-latency-ms", "inf", "must be a number in [0, 1000] ms, got inf"),
    ("--servos", "0", "must be in [1, 253], got 0"),
    ("--servos", "254", "must be in [1, 253], got 254"),
    ("--servos", "two", "must be an integer in [1, 253], got 'two'"),
    ("--seed", "-1", "must be >= 0, got -1"),
])
def test_emulate_option_errors_are_one_usage_line_with_status_2(capsys, option, value, allowed):
    """Issue 17 item 7: each bad value is refused at parse time (exit 2, the option and its
    range named), not a ValueRangeError traceback once the emulator starts."""
    with pytest.raises(SystemExit) as stopped:
        _emulate_parser().parse_args(["emulate", option, value])
    assert stopped.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith(f"jaxuvms emulate: error: argument {option}: ")
    assert allowed in error


def _start_emulator(*args):
    """``run_emulator(*args)`` in a child process: (process, the pty path it printed first)."""
    code = f"from jaxuvms.hardware.emulate import run_emulator; run_emulator{args!r}"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    return proc, proc.stdout.readline().strip()


@needs_pty
def test_emulator_servos_listen_at_the_chosen_baud_rate():
    """--baudrate sets the servos' Baud Rate register: at 57600 bps they answer (factory
    1 Mbps servos ignored such a bus: every read timed out)."""
    proc, path = _start_emulator(2, 57600)
    try:
        with ServoBus(open_serial(path, 57600), timeout_s=0.5) as bus:
            assert [bus.read_items(i, "baud_rate")["baud_rate"] for i in (1, 2)] == [34, 34]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0 and "the client flushed its unsent output 0 times" in out
    finally:
        proc.kill()
        proc.stdout.close()
        proc.stderr.close()


@needs_pty
def test_emulator_warns_when_the_client_flushed_its_output():
    """A client's reset_output_buffer (tcflush TCOFLUSH) can lose packets in the kernel: the
    emulator counts it and warns on stderr when it stops."""
    import serial

    proc, path = _start_emulator()
    try:
        port = serial.Serial(path)
        port.reset_output_buffer()
        port.write(p.build_action())
        port.close()
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0
        assert "read 6 bytes; the client flushed its unsent output 1 times" in out
        assert "warning: the client discarded its unsent output (tcflush TCOFLUSH)" in err
    finally:
        proc.kill()
        proc.stdout.close()
        proc.stderr.close()
