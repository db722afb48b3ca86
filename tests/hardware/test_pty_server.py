"""The pty front end under load: it blocks instead of ticking, reads while the plant steps,
keeps packets split across reads, loses no SYNC_WRITE under CPU load, sees client flushes.

Issue 17 item 10. The client runs in its own process (as a Dynamixel tool would), the server
in this one, so the server's threads compete only with the load, not with the client.
"""

import os
import subprocess
import sys
import time

import pytest

from jaxuvms.hardware import protocol as p
from jaxuvms.hardware.virtual import TICK_S, FirstOrderServoPlant, PtyServer, VirtualBus

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty") or sys.platform == "win32",
                                reason="needs os.openpty and termios")

IDS = (1, 2, 3, 4)
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(__file__)))


class CountingPlant(FirstOrderServoPlant):
    """First-order servos that count their ticks and can be made slow (seconds per tick)."""

    def __init__(self, seconds_per_tick=0.0):
        super().__init__()
        self.ticks = 0
        self.seconds_per_tick = seconds_per_tick

    def advance(self, dt, commands):
        self.ticks += 1
        time.sleep(self.seconds_per_tick)
        return super().advance(dt, commands)


class TickEveryMs(FirstOrderServoPlant):
    """The same servos without ``at_rest``: the bus must compute every tick."""

    at_rest = None


class RecordingBus(VirtualBus):
    """Every packet the bus parsed, in order."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.packets = []

    def _dispatch(self, raw, now):
        self.packets.append(raw)
        return super()._dispatch(raw, now)


def _client(code, *args):
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc, timeout):
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return out


# --- the bus: idle time is counted, not computed -----------------------------------------------


def test_sync_at_rest_computes_one_tick_and_matches_ticking_every_ms():
    """An idle bus catches up 1 s in one tick; through a motion and a rest the registers are
    byte for byte those of a bus that computes all 3000 ticks."""
    plant = CountingPlant()
    lazy, full = VirtualBus(IDS, plant=plant), VirtualBus(IDS, plant=TickEveryMs())
    for bus in (lazy, full):
        bus.sync(0.0)
        bus.sync(1.0)
    assert plant.ticks == 1 and lazy.at_rest()
    for bus in (lazy, full):
        bus.feed(p.build_write(p.BROADCAST_ID, 24, b"\x01"), 1.0)
        bus.feed(p.build_sync_write(30, {i: (400 + 50 * i).to_bytes(2, "little") for i in IDS}),
                 1.0)
    assert not lazy.at_rest()
    for t in (1.02, 1.05, 1.5, 3.0):  # moving, moving, arrived, idle
        for bus in (lazy, full):
            bus.sync(t)
        assert [bytes(s.table) for s in lazy.servos] == [bytes(s.table) for s in full.servos]
    assert lazy.at_rest() and plant.ticks < 300  # the motion's ticks, not 3000
    assert lazy._ticks == full._ticks == round(3.0 / TICK_S)


def test_alarm_still_fires_at_rest():
    """A forced OVERLOAD shuts torque down at the next sync even though nothing moves."""
    bus = VirtualBus(IDS, plant=CountingPlant())
    bus.sync(0.0)
    bus.sync(1.0)
    bus.servo(2).forced_errors = p.ErrorFlag.OVERLOAD
    bus.sync(5.0)
    assert bus.servo(2).get("torque_limit") == 0 and bus.servo(1).get("torque_limit") == 1023


# --- the server --------------------------------------------------------------------------------


def test_idle_server_sleeps_in_select():
    """Idle, the server computes no ticks (it used to wake every 10 ms and compute 10: about
    13 % of a core), and its first reply after the idle time is still right."""
    plant = CountingPlant()
    with PtyServer(VirtualBus(IDS, plant=plant)) as server:
        time.sleep(0.3)
        assert plant.ticks <= 1
        code = ("import sys; from jaxuvms.hardware.bus import ServoBus, open_serial\n"
                "with ServoBus(open_serial(sys.argv[1]), timeout_s=1) as bus:\n"
                "    print(bus.read_items(3, 'present_position')['present_position'])")
        assert _finish(_client(code, server.port_name), 30).strip() == "512"
        assert server.serving


def test_slow_plant_step_neither_stops_reading_nor_cuts_a_split_packet():
    """A plant taking 150 ms per tick (a JAX-stepped arm on a loaded machine) while a packet
    arrives in two pieces 20 ms apart: the server reads both pieces on arrival and keeps the
    packet. (Reading in the plant's thread, the second piece was read 150 ms late, the packet
    taken for one cut by a 100 ms gap and dropped: the READ below timed out.)"""
    plant = CountingPlant(seconds_per_tick=0.15)
    bus = RecordingBus(IDS, plant=plant)
    goal = p.build_sync_write(30, {i: (600).to_bytes(2, "little") for i in IDS})
    read = p.build_read(1, 30, 2)
    code = ("import sys, time, serial\n"
            "s = serial.Serial(sys.argv[1], timeout=3)\n"
            "goal, read = bytes.fromhex(sys.argv[2]), bytes.fromhex(sys.argv[3])\n"
            "time.sleep(0.05); s.write(goal + read[:3]); time.sleep(0.02); s.write(read[3:])\n"
            "print(s.read(8).hex())")
    with PtyServer(bus) as server:
        proc = _client(code, server.port_name, goal.hex(), read.hex())
        reply = bytes.fromhex(_finish(proc, 30).strip())
    assert bus.packets == [goal, read]
    assert p.parse_status(reply, read).params == (600).to_bytes(2, "little")


def _busy(n):
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


SDK_CLIENT = """
import sys, time
import dynamixel_sdk as sdk
handler = sdk.PortHandler(sys.argv[1])
assert handler.openPort() and handler.setBaudRate(1_000_000)
ph = sdk.PacketHandler(1.0)
for k in range(int(sys.argv[2])):
    start, size = [(24, 1), (32, 2), (30, 2)][k % 3]
    group = sdk.GroupSyncWrite(handler, ph, start, size)
    for servo_id in (1, 2, 3, 4):
        value = k % 2 if start == 24 else k % 1000 + servo_id
        group.addParam(servo_id, list(value.to_bytes(size, "little")))
    assert group.txPacket() == sdk.COMM_SUCCESS
handler.closePort()
"""


def _expected_sync_writes(n):
    packets = []
    for k in range(n):
        start, size = [(24, 1), (32, 2), (30, 2)][k % 3]
        packets.append(p.build_sync_write(start, {
            i: (k % 2 if start == 24 else k % 1000 + i).to_bytes(size, "little") for i in IDS}))
    return packets


def test_sdk_sync_writes_back_to_back_under_cpu_load_lose_none():
    """The official SDK writes 1200 unanswered SYNC_WRITEs (torque enable, moving speed, goal
    in turn) back to back while two busy processes load both cores: the bus parses every one,
    in order, within 20 s, and the RAM holds the last of each. (Before, 3 to 220 of 1000 were
    lost this way: partial packets taken as cut by a 100 ms gap measured at read time.)"""
    pytest.importorskip("dynamixel_sdk")
    n = 1200
    bus = RecordingBus(IDS)
    load = _busy(2)
    try:
        with PtyServer(bus) as server:
            start = time.monotonic()
            _finish(_client(SDK_CLIENT, server.port_name, n), 20)
            while len(bus.packets) < n and time.monotonic() - start < 20:
                time.sleep(0.01)
            elapsed = time.monotonic() - start
    finally:
        for proc in load:
            proc.kill()
            proc.wait()
    assert bus.packets == _expected_sync_writes(n)
    assert elapsed < 20
    last = {24: n - 3, 32: n - 2, 30: n - 1}  # the last k of each kind (n % 3 == 0)
    for servo in bus.servos:
        i = servo.servo_id
        assert servo.get("torque_enable") == last[24] % 2
        assert servo.get("moving_speed") == last[32] % 1000 + i
        assert servo.get("goal_position") == last[30] % 1000 + i


def test_client_output_flushes_are_counted():
    """pyserial's reset_output_buffer (tcflush TCOFLUSH) on the client's side of the pty is seen
    by the server (packet mode), so the emulator can warn that writes may have been lost."""
    code = ("import sys, time, serial\n"
            "s = serial.Serial(sys.argv[1])\n"
            "for _ in range(3):\n"
            "    s.reset_output_buffer(); s.write(bytes.fromhex(sys.argv[2])); time.sleep(0.05)\n")
    bus = RecordingBus(IDS)
    with PtyServer(bus) as server:
        _finish(_client(code, server.port_name, p.build_action().hex()), 30)
        time.sleep(0.1)
        assert server.client_output_flushes == 3
        assert server.bytes_read == 3 * len(p.build_action())
    assert bus.packets == [p.build_action()] * 3


def test_stop_without_start_and_twice_is_harmless():
    server = PtyServer(VirtualBus(IDS))
    server.stop()
    server.start()
    server.stop()
    server.stop()
    assert not server.serving
