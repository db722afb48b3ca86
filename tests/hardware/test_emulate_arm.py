"""``jaxuvms emulate --plant arm``: the simulated arm behind the pty, in blocks of ticks, with
its real-time counters (issue 20 item 1).

The arm's program (``arm_plant.advance_arm_ticks``) compiles once per process; the module
fixture pays for it, every other plant of this module reuses it (its parameters and state are
arguments, not constants).
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxuvms.cli import main
from jaxuvms.dynamics import bench_arm
from jaxuvms.dynamics.bench_io import save_bench
from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware import emulate
from jaxuvms.hardware.arm_plant import (ArmServoPlant, BlockArmServoPlant, compliance_registers,
                                        compliance_rounding)
from jaxuvms.hardware.bus import ServoBus, open_serial
from jaxuvms.hardware.protocol import ErrorFlag, ValueRangeError
from jaxuvms.hardware.virtual import (TICK_S, FirstOrderServoPlant, PtyServer, ServoCommand,
                                      ServoState, TickLateness, VirtualBus, VirtualPort)

IDS = (1, 2, 3, 4)
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(__file__)))
needs_pty = pytest.mark.skipif(not hasattr(os, "openpty") or sys.platform == "win32",
                               reason="needs os.openpty and termios")
# Joint 2 horizontal (links 2-4 along the horizontal), links 3 and 4 pointing up again.
HORIZONTAL = np.radians([0.0, 90.0, -90.0, 0.0])


@pytest.fixture(scope="module")
def block_plant():
    """A fresh BlockArmServoPlant at rest at ``q0`` (compiled once for the module)."""
    BlockArmServoPlant(dtype="float64")
    return lambda q0=None, params=None: BlockArmServoPlant(params, q0, dtype="float64")


def command(goal=512, speed=0, torque=1023, enabled=True, margins=(1, 1), slopes=(32, 32),
            punch=32):
    return ServoCommand(goal, speed, torque, enabled, *margins, *slopes, punch, False)


# Joint 1 crosses its goal (the CW/CCW compliance pair switches inside a block), joint 2 is
# speed-limited, joint 3 torque-limited with wide margins, joint 4 unpowered (falls).
COMMANDS = [command(600, margins=(2, 9), slopes=(16, 64)), command(420, speed=60),
            command(700, torque=300, margins=(4, 6), punch=80), command(512, enabled=False)]


def _assert_plants_agree(blocks, singles, got, want):
    """The two plants' states to 1e-12 and the servo states they returned to 1e-9."""
    np.testing.assert_allclose(blocks.state.q, singles.state.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(blocks.state.dq, singles.state.dq, rtol=0, atol=1e-12)
    for a, b in zip(got, want):
        assert (a.position, a.speed, a.load) == pytest.approx((b.position, b.speed, b.load),
                                                              abs=1e-9)


def test_a_block_of_ticks_equals_the_same_ticks_one_call_each(block_plant):
    """``advance_ticks(n)`` = n calls of ``advance(TICK_S)``: states to 1e-12 rad and rad/s,
    the reported position/speed/load to 1e-9 register units, for blocks of 1 to 300 ticks in
    a row of commands; and = ``ArmServoPlant``'s tick, one jitted call a tick (the in-process
    ``hardware --emulate`` plant), at the same tolerance (checked at full length in
    test_block_plant_equals_the_in_process_arm_plant)."""
    q0 = np.radians([-10.0, 30.0, -20.0, 40.0])
    blocks, singles = block_plant(q0), block_plant(q0)
    moved = 0.0
    for n, cmds in ((1, COMMANDS), (7, COMMANDS), (64, COMMANDS), (300, COMMANDS),
                    (37, COMMANDS[::-1])):
        got = blocks.advance_ticks(n, cmds)
        for _ in range(n):
            want = singles.advance(TICK_S, cmds)
        _assert_plants_agree(blocks, singles, got, want)
        moved = max(moved, float(np.abs(np.asarray(blocks.state.q) - q0).max()))
    assert moved > 0.2  # it did move (joint 4 falls)
    with pytest.raises(ValueRangeError, match="n_ticks = 0 is out of range"):
        blocks.advance_ticks(0, COMMANDS)
    with pytest.raises(ValueRangeError, match="ticks of 0.001 s"):
        blocks.advance(0.002, COMMANDS)


@pytest.mark.slow
def test_block_plant_equals_the_in_process_arm_plant(block_plant):
    """Against ``ArmServoPlant`` (its own program, ``advance_arm``): 2 s in blocks of 100
    ticks = 2000 single ticks, 1e-12. Slow: it compiles the second program."""
    q0 = np.radians([-10.0, 30.0, -20.0, 40.0])
    blocks, singles = block_plant(q0), ArmServoPlant(q0=q0, dtype="float64")
    for k in range(20):
        cmds = COMMANDS if k % 2 else COMMANDS[::-1]
        got = blocks.advance_ticks(100, cmds)
        for _ in range(100):
            want = singles.advance(TICK_S, cmds)
        _assert_plants_agree(blocks, singles, got, want)


class CallCounting(BlockArmServoPlant):
    """The block plant, counting its calls (ticks per call)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = []

    def advance(self, dt, commands):
        self.calls.append(1)
        return super().advance(dt, commands)

    def advance_ticks(self, n_ticks, commands):
        self.calls.append(n_ticks)
        return super().advance_ticks(n_ticks, commands)


class OneCallATick(BlockArmServoPlant):
    """The same plant without ``advance_ticks``: the bus calls it once a tick."""

    advance_ticks = None


def _two_buses(block_plant):
    block_plant()  # compiled
    counting = CallCounting(q0=HORIZONTAL, dtype="float64")
    single = OneCallATick(q0=HORIZONTAL, dtype="float64")
    buses = VirtualBus(IDS, plant=counting), VirtualBus(IDS, plant=single)
    goal = {1: 600, 2: 830, 3: 400, 4: 512}
    for bus in buses:
        bus.sync(0.0)
        for i in IDS:
            bus.servo(i).write(30, goal[i].to_bytes(2, "little"))
            bus.servo(i).write(24, b"\x01")
    return buses, counting, single


def _assert_same(buses, counting, single):
    assert buses[0].ticks == buses[1].ticks
    np.testing.assert_allclose(counting.state.q, single.state.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(counting.state.dq, single.state.dq, rtol=0, atol=1e-12)
    assert [bytes(s.table) for s in buses[0].servos] == [bytes(s.table) for s in buses[1].servos]


def test_the_bus_advances_the_ticks_between_packets_in_one_call(block_plant):
    """Between two packets the bus calls the plant once for all the ticks; the registers and
    the arm then equal a bus that calls a plant without ``advance_ticks`` every tick. While
    an alarm shutdown is due (it changes Torque Limit when the first state is written), one
    tick comes first, then the rest in one call: again equal."""
    buses, counting, single = _two_buses(block_plant)
    for bus in buses:
        bus.sync(0.2505)
    assert counting.calls == [250] and buses[0].ticks == 250
    _assert_same(buses, counting, single)
    assert buses[0].servo(1).get("present_position") > 560  # it moved
    for bus in buses:  # OVERLOAD is in Shutdown by default: torque off at the next state
        bus.servo(2).forced_errors = ErrorFlag.OVERLOAD
        bus.sync(0.4005)
    assert counting.calls == [250, 1, 149] and buses[0].servo(2).get("torque_limit") == 0
    _assert_same(buses, counting, single)


def test_the_servos_power_on_with_the_benchs_compliance(block_plant):
    """The plant takes compliance from the registers, so a bench's compliance reaches it
    through them: VirtualBus powers the servos on with the bench's margin, slope step and
    punch (the seed's are the factory defaults 1, 32, 32); values no register holds are the
    nearest (slope in log) and said so."""
    seed = VirtualBus(IDS, plant=block_plant())
    assert [(s.get("cw_compliance_margin"), s.get("ccw_compliance_slope"), s.get("punch"))
            for s in seed.servos] == [(1, 32, 32)] * 4
    exact = bench_arm.updated(bench_arm.seed_bench("float64"), compliance_margin=[0, 1, 3, 7],
                              compliance_slope=[2, 16, 64, 128], punch=[32, 50, 100, 1023])
    bus = VirtualBus(IDS, plant=block_plant(params=exact))
    for name, want in (("cw_compliance_margin", [0, 1, 3, 7]),
                       ("ccw_compliance_margin", [0, 1, 3, 7]),
                       ("cw_compliance_slope", [2, 16, 64, 128]),
                       ("ccw_compliance_slope", [2, 16, 64, 128]), ("punch", [32, 50, 100, 1023])):
        assert [s.get(name) for s in bus.servos] == want
    assert compliance_rounding(exact) == []
    fitted = bench_arm.updated(exact, compliance_margin=[0.4, 1, 3, 7],
                               compliance_slope=[2, 22, 64, 128], punch=[10, 50, 100, 1023])
    assert compliance_registers(fitted)["cw_compliance_slope"] == [2, 16, 64, 128]
    assert compliance_rounding(fitted) == [
        "compliance_margin [0.4, 1.0, 3.0, 7.0] served as [0, 1, 3, 7]",
        "compliance_slope [2.0, 22.0, 64.0, 128.0] served as [2, 16, 64, 128]",
        "punch [10.0, 50.0, 100.0, 1023.0] served as [32, 50, 100, 1023]"]


# --- the counters ----------------------------------------------------------------------------


class FakeClock:
    """A clock that reads the next of ``times`` on each call."""

    def __init__(self, *times):
        self.times = list(times)

    def __call__(self):
        return self.times.pop(0)


def test_lateness_counts_each_tick_from_its_due_time():
    """Exact, on a fake clock: a call begun at 1.000 s returning at 1.0505 s with ticks due
    at 1.001..1.040 s (40 ticks): worst 49.5 ms; later than 20 ms are those due before
    1.0305 s (30 ticks); a second call of 10 ticks due at 1.041..1.050 s, returning at
    1.0525 s, 2.5-11.5 ms late: none late. 50 ticks = 0.05 s simulated in 0.0525 s of
    computing."""
    late = TickLateness(late_s=0.02, clock=FakeClock(1.0505, 1.0525))
    late.record(first_due=1.001, n_ticks=40, started=1.0)
    assert (late.ticks, late.late_ticks) == (40, 30)
    assert late.worst_s == pytest.approx(0.0495, abs=1e-12)
    late.record(first_due=1.041, n_ticks=10, started=1.0505)
    assert (late.ticks, late.late_ticks) == (50, 30)
    assert late.worst_s == pytest.approx(0.0495, abs=1e-12)
    assert late.real_time_factor == pytest.approx(0.05 / 0.0525, rel=1e-12)
    assert TickLateness().real_time_factor is None
    with pytest.raises(ValueRangeError, match="late_s = 0 is out of range"):
        TickLateness(late_s=0)


class ThreeTicks:
    """Servos that move for three ticks, then rest (``at_rest``)."""

    def __init__(self):
        self.ticks = 0

    def initial_state(self, index):
        return ServoState(512.0, 0.0, 0.0)

    def at_rest(self, commands):
        return self.ticks >= 3

    def advance(self, dt, commands):
        self.ticks += 1
        return [ServoState(512.0 + min(self.ticks, 3), 1.0, 0.0)] * len(commands)


def test_the_bus_records_the_ticks_it_computes_and_not_those_at_rest():
    """On the bus, with a fake wall clock read before and after each call of the plant: three
    moving ticks, due at 10.001..10.003 s, computed at 10.011-10.0116 s, then a tick at rest
    and the ticks counted at rest up to 10.0105 s. The moving ticks are recorded with their
    due times (10.2, 9.4, 8.6 ms late: one later than 10 ms); the resting ones are not."""
    bus = VirtualBus(IDS, plant=ThreeTicks())
    bus.lateness = TickLateness(late_s=0.01, clock=FakeClock(
        10.011, 10.0112, 10.0112, 10.0114, 10.0114, 10.0116, 10.0116))
    bus.sync(10.0)
    bus.sync(10.0105)
    assert bus.ticks == 10 and bus.plant.ticks == 4
    late = bus.lateness
    assert (late.ticks, late.late_ticks) == (3, 1)
    assert late.worst_s == pytest.approx(0.0102, abs=1e-12)
    assert late.compute_s == pytest.approx(0.0006, abs=1e-12)
    assert not late.clock.times  # the resting tick's start stamp was the last read


class SlowTicks(FirstOrderServoPlant):
    """First-order servos that never rest; their first ``slow`` ticks take 30 ms each."""

    at_rest = None

    def __init__(self, slow=20):
        super().__init__()
        self.slow = slow

    def advance(self, dt, commands):
        if self.slow > 0:
            self.slow -= 1
            time.sleep(0.03)
        return super().advance(dt, commands)


@needs_pty
def test_a_slow_plant_is_counted_late_by_the_server():
    """No timing assertion: the first 10 ticks take at least 30 ms each, so the first of them
    is returned at least 30 ms after it was due (> the 20 ms threshold), and computing them
    took at least 0.3 s."""
    with PtyServer(VirtualBus(IDS, plant=SlowTicks(slow=10))) as server:
        while server.lateness.ticks < 10:
            time.sleep(0.05)
    late = server.lateness
    assert late.late_ticks >= 1 and late.worst_s >= 0.03 and late.compute_s >= 0.3


SLOW_EMULATOR = """
import time
from jaxuvms.hardware.emulate import run_emulator
from jaxuvms.hardware.virtual import FirstOrderServoPlant

class SlowTicks(FirstOrderServoPlant):  # the first 20 ticks take 30 ms each
    at_rest = None
    slow = 20
    def advance(self, dt, commands):
        if self.slow > 0:
            self.slow -= 1
            time.sleep(0.03)
        return super().advance(dt, commands)

run_emulator(plant=SlowTicks(), plant_name="slow first-order servos")
"""


@needs_pty
def test_the_emulator_warns_once_when_it_falls_behind_and_says_so_in_its_summary():
    import signal

    proc = subprocess.Popen([sys.executable, "-c", SLOW_EMULATOR], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout.readline().startswith("/dev/")
        assert "slow first-order servos" in proc.stdout.readline()
        time.sleep(1.0)  # several 0.2 s checks, each after late ticks
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0
    warnings = [line for line in err.splitlines() if "fell behind real time" in line]
    assert len(warnings) == 1 and "more than 20 ms after they were due" in warnings[0]
    summary = [line for line in out.splitlines() if line.startswith("# real time:")]
    assert len(summary) == 1 and summary[0].endswith("fell behind real time")
    assert "ticks later than 20 ms" in summary[0] and "real-time factor" in summary[0]


# --- the arm on the pty ----------------------------------------------------------------------


def _serve_and_hold(plant, seconds):
    """Serve ``plant`` on a pty; a ServoBus client holds every joint where it starts (goal =
    present, torque on) for ``seconds`` of real time, then reads each servo's state."""
    with PtyServer(VirtualBus(IDS, plant=plant)) as server:
        with ServoBus(open_serial(server.port_name), timeout_s=0.5) as bus:
            start = [bus.read_state(i).position for i in IDS]
            bus.sync_write_items({i: {"goal_position": c} for i, c in zip(IDS, start)})
            bus.sync_write_items({i: {"torque_enable": 1} for i in IDS})
            time.sleep(seconds)
            held = [bus.read_state(i) for i in IDS]
            assert bus.stats.timeouts == 0
    return start, held, server


def _gravity_units(plant):
    """The static gravity torque of the plant's pose, by hand from the geometry (not the
    model's dynamics): joints 2-4 pitch about parallel horizontal axes, link i's centre at
    ``link_com`` along it, the next joint at ``link_length``, 0 rad upright, so a link whose
    absolute pitch is ``a`` puts its centre ``c sin a`` out; ``G_i = dV/dq_i = -g sum over
    the links from i of m_k x_k`` (x_k their centres' horizontal distance from joint i), as
    ``tau = G`` at rest in (5.1). Over the stall torque in Present Load units (1023 = stall,
    counter-clockwise positive); joint 1's axis is vertical: 0."""
    pr = plant.params
    m, length, com = (np.asarray(getattr(pr, f)) for f in ("link_mass", "link_length",
                                                             "link_com"))
    pitch = np.cumsum(np.asarray(plant.state.q)[1:] + np.asarray(pr.zero_offset)[1:])  # links 2-4
    units = [0.0]
    for i in range(3):  # joints 2, 3, 4 (links 2-4 are indices 1-3)
        moment, reach = 0.0, 0.0  # reach: horizontal distance from joint i to link k's joint
        for k in range(i, 3):
            moment += m[k + 1] * (reach + com[k + 1] * np.sin(pitch[k]))
            reach += length[k + 1] * np.sin(pitch[k])
        units.append(-float(pr.gravity) * moment / float(pr.stall_torque[i + 1]) * 1023)
    return np.array(units)


@needs_pty
def test_present_load_of_a_joint_held_horizontal_is_its_gravity_torque(block_plant):
    """Without friction the arm settles where the servo's drive carries gravity (static
    equilibrium): Present Load of joint 2, holding link 2 horizontal and links 3-4 upright at
    its end, equals its static gravity torque over the stall torque (1023 = stall) to the
    register's count, about -90 (clockwise: gravity pulls q2 further positive). Joints 3 and 4
    (upright, under 2 units of gravity) and joint 1 (axis vertical) read 0 or at most the
    punch (32): a load under the punch is carried by the servo switching between no drive
    inside its margin and the punch outside it. Served through the pty in real time."""
    frictionless = bench_arm.updated(bench_arm.seed_bench("float64"), static_friction=[0.0] * 4,
                                     viscous_friction=[0.0] * 4)
    plant = block_plant(HORIZONTAL, frictionless)
    start, held, server = _serve_and_hold(plant, 0.8)
    gravity = _gravity_units(plant)
    assert gravity[1] < -80 and np.abs(gravity[[0, 2, 3]]).max() < 5
    assert held[1].load == pytest.approx(gravity[1], abs=1.5)
    assert held[0].load == 0 and abs(held[2].load) <= 32 and abs(held[3].load) <= 32
    assert held[1].position - start[1] >= 3  # it sagged until the drive carried the load
    assert server.lateness.ticks >= 700 and server.lateness.real_time_factor > 0


@needs_pty
def test_static_friction_carries_part_of_the_load_once_the_joint_sticks(block_plant):
    """With the seed's Coulomb friction (80 counts on joint 2) the joint sags, then sticks
    (the implicit friction step): the servo's load on joint 2 is between gravity less static
    friction and gravity."""
    plant = block_plant(HORIZONTAL)
    _, held, _ = _serve_and_hold(plant, 0.5)
    gravity = _gravity_units(plant)[1]
    friction = float(plant.params.static_friction[1] / plant.params.stall_torque[1]) * 1023
    assert gravity - 1 <= held[1].load <= gravity + friction + 1
    assert held[1].load < 0


# --- the command line ------------------------------------------------------------------------


def test_arm_servo_count_is_the_bench_arms():
    assert emulate.ARM_SERVOS == bench_arm.N_JOINTS


@pytest.mark.parametrize("argv, message", [
    (["--plant", "arm", "--servos", "3"], "--plant arm serves exactly 4 servos (joints 1-4, "
                                          "IDs 1-4); --servos must be 4 or left out, got 3"),
    (["--start-deg", "0", "0", "0", "0"], "--start-deg needs --plant arm"),
    (["--bench", "x.toml"], "--bench needs --plant arm"),
    (["--plant", "arm", "--bench", "no-such.toml"], "--bench no-such.toml: no bench file"),
    (["--plant", "arm", "--start-deg", "0", "151", "0", "0"],
     "argument --start-deg: must be in -150.15..149.85 deg (the servo's 0..300 deg, 0 = 512 "
     "counts), got 151"),
    (["--plant", "arm", "--start-deg", "0", "nan", "0", "0"],
     "argument --start-deg: must be in -150.15..149.85 deg (the servo's 0..300 deg, 0 = 512 "
     "counts), got nan"),
    (["--plant", "arm", "--start-deg", "0", "0"], "argument --start-deg: expected 4 arguments"),
    (["--plant", "wobbly"], "argument --plant: invalid choice: 'wobbly'"),
])
def test_emulate_option_errors_are_one_line_with_status_2(argv, message, capsys):
    """Refused before any work (no compilation, no pty): exit 2, one line naming the option."""
    try:
        code = main(["emulate", *argv])
    except SystemExit as exc:  # argparse
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("jaxuvms emulate: error: ") and message in err[-1]
    assert len([line for line in err if "error" in line]) == 1


def test_hardware_bench_option_errors(tmp_path, capsys):
    assert main(["hardware", "--port", "/dev/null", "--bench", "b.toml", "--out",
                 str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == ("jaxuvms hardware: error: --bench needs "
                                               "--emulate (it sets the simulated arm's "
                                               "parameters)")
    bad = tmp_path / "bad.toml"
    save_bench(bench_arm.seed_bench("float64"), bad)
    bad.write_text(bad.read_text().replace("punch = [32.0,", "punch = [-5.0,"))
    assert main(["hardware", "--emulate", "--bench", str(bad), "--out", str(tmp_path)]) == 2
    line = capsys.readouterr().err.strip()
    assert line.startswith(f"jaxuvms hardware: error: --bench {bad}: ") and "servo.punch" in line


def test_the_run_record_is_added_to_the_loops_summary(tmp_path, capsys):
    """``run_and_report(..., record=)`` (what ``hardware --emulate`` passes: the plant, the
    bench file and its SHA-256) lands in summary.json as ``emulated``, beside everything the
    loop wrote; on the cheap first-order servos and the open-loop mode."""
    from jaxuvms.hardware.cli import run_and_report
    from jaxuvms.hardware.loop import LoopConfig, jitted_compensator

    vbus = VirtualBus(IDS, plant=FirstOrderServoPlant([648, 546, 376, 512]))
    port = VirtualPort(vbus)
    bus = ServoBus(port, timeout_s=0.005, clock=port.clock)
    record = {"bench_file": "b.toml", "bench_sha256": "ab" * 32, "bench_params": {"punch": [1]}}
    assert run_and_report(bus, LoopConfig(mode="open", duration_s=0.5), tmp_path,
                          record=record, controller=jitted_compensator("open", 16.0),
                          clock=port.clock, sleep=port.advance) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["emulated"] == record
    assert summary["stop_reason"] == "completed" and summary["cycles"] == 8
    assert f"wrote {tmp_path / 'summary.json'}" in capsys.readouterr().out


@pytest.mark.slow
def test_hardware_emulate_records_the_bench_file_in_its_summary(tmp_path, capsys):
    """``hardware --emulate --bench FILE``: the run uses the file's arm (heavier links, other
    friction) and its summary.json names the file, its SHA-256 and every parameter. Slow: it
    compiles the in-process plant and the compensator."""
    import hashlib

    params = bench_arm.updated(bench_arm.seed_bench("float64"),
                               link_mass=[0.1, 0.3, 0.25, 0.1], static_friction=[0.05] * 4)
    path = save_bench(params, tmp_path / "bench.toml")
    out = tmp_path / "run"
    assert main(["hardware", "--emulate", "--bench", str(path), "--mode", "pid",
                 "--duration", "1", "--out", str(out), "--timeout-ms", "5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop_reason"] == "completed" and summary["cycles"] == 16
    record = summary["emulated"]
    assert record["bench_file"] == str(path)
    assert record["bench_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert record["bench_params"]["link_mass"] == [0.1, 0.3, 0.25, 0.1]
    assert set(record["bench_params"]) == set(bench_arm.FIELD_SHAPES)
    assert record["compliance_registers"]["punch"] == [32] * 4
    assert len(record["start_rad"]) == 4
    assert "wrote" in capsys.readouterr().out


@needs_pty
@pytest.mark.slow
def test_jaxuvms_emulate_plant_arm_serves_the_arm_from_a_bench_file(tmp_path):
    """The command itself, in its own process (it compiles the arm: slow): ``--plant arm
    --start-deg 0 90 -90 0 --bench FILE``; a ServoBus reads the start pose in counts and, held,
    joint 2's gravity load; Ctrl-C ends it with the real-time summary."""
    import signal

    path = save_bench(bench_arm.updated(bench_arm.seed_bench("float64"),
                                        static_friction=[0.0] * 4), tmp_path / "bench.toml")
    proc = subprocess.Popen([sys.executable, "-m", "jaxuvms", "emulate", "--plant", "arm",
                             "--start-deg", "0", "90", "-90", "0", "--bench", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        port = proc.stdout.readline().strip()
        banner = proc.stdout.readline()
        assert "simulated Chapter 5 arm (bench file" in banner and "0 90 -90 0 deg" in banner
        with ServoBus(open_serial(port), timeout_s=0.5) as bus:
            start = [bus.read_state(i).position for i in IDS]
            assert start == [512, 512 + round(90 / ct.DEG_PER_COUNT),
                             512 - round(90 / ct.DEG_PER_COUNT), 512]
            bus.sync_write_items({i: {"goal_position": c} for i, c in zip(IDS, start)})
            bus.sync_write_items({i: {"torque_enable": 1} for i in IDS})
            time.sleep(1.0)
            assert -95 < bus.read_state(2).load < -85  # gravity, as in the default test
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "# real time: " in out and "real-time factor" in out
