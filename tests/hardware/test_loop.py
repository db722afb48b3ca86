"""The hardware loop against the virtual bus backed by the simulated arm.

Everything but the CLI test runs on VirtualPort's virtual clock (``sleep`` advances it), so
a 3 s run costs the plant's simulation time, not 3 s. Oracles: the CSV against the summary,
the bus traffic against the safety sequence, the virtual servos' Torque Enable byte, and the
simulated bench (``jaxuvms.studies.bench``) for the commands.
"""

import functools
import json
import math
import threading

import jax
import numpy as np
import pytest

from jaxuvms.studies import bench as bench_sim
from jaxuvms.control.bench import MODES, BenchMeasurement, BenchReference, compensator
from jaxuvms.dynamics import bench_arm
from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware import protocol as p
from jaxuvms.hardware.arm_plant import ArmServoPlant
from jaxuvms.hardware.bus import ServoBus
from jaxuvms.hardware.loop import (CSV_NAME, SUMMARY_NAME, LoopConfig, csv_columns,
                                   jitted_compensator, load_samples, run_loop)
from jaxuvms.hardware.virtual import Faults, Timing, VirtualBus, VirtualPort

IDS = (1, 2, 3, 4)
JOINTS = range(1, 5)


@functools.lru_cache(maxsize=None)
def controller(mode, rate_hz=16.0):
    return jitted_compensator(mode, rate_hz)


class ScriptedPort(VirtualPort):
    """A VirtualPort that calls ``actions[n]()`` when the n-th goal SYNC_WRITE (cycle n - 1,
    the start-up goal = present write is number 0) has been sent."""

    def __init__(self, bus, actions=None):
        super().__init__(bus)
        self.actions = dict(actions or {})
        self.goal_writes = 0

    def write(self, data):
        n = super().write(data)
        if data[2] == p.BROADCAST_ID and data[4] == p.Instruction.SYNC_WRITE and data[5] == 30:
            action = self.actions.pop(self.goal_writes, None)
            self.goal_writes += 1
            if action is not None:
                action()
        return n


def make_rig(*, timing=Timing(usb_latency_s=1e-3), faults=None, q0=None, rate_hz=16.0,
             actions=None, timeout_s=0.005):
    plant = ArmServoPlant(q0=bench_sim.initial_arm(rate_hz).q if q0 is None else q0)
    vbus = VirtualBus(IDS, plant=plant, timing=timing, faults=faults)
    port = ScriptedPort(vbus, actions)
    bus = ServoBus(port, timeout_s=timeout_s, retries=1, clock=port.clock)
    return vbus, port, bus


def run(bus, port, tmp_path, mode="nn", duration_s=2.0, rate_hz=16.0, **config):
    cfg = LoopConfig(mode=mode, duration_s=duration_s, rate_hz=rate_hz, **config)
    return run_loop(bus, cfg, tmp_path, controller=controller(mode, rate_hz),
                    clock=port.clock, sleep=port.advance)


def torque_bytes(vbus):
    return [s.get("torque_enable") for s in vbus.servos]


def joints(data, name):
    return np.stack([data[f"{name}_{j}"] for j in JOINTS], axis=1)


def packets(written: bytes):
    """Split the host's byte stream into packets."""
    out, i = [], 0
    while i < len(written):
        size = written[i + 3] + 4
        out.append(p.decode_packet(written[i:i + size]))
        i += size
    return out


def assert_log_intact(tmp_path, summary):
    text = (tmp_path / CSV_NAME).read_text()
    assert text.endswith("\n")
    data = load_samples(tmp_path / CSV_NAME)
    assert list(data) == csv_columns()
    assert len(data["k"]) == summary["cycles"]
    np.testing.assert_array_equal(data["k"], np.arange(summary["cycles"]))
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["stop_reason"] == summary[
        "stop_reason"]
    return data


# --- end to end ---------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", MODES)
def test_loop_runs_each_mode_with_complete_csv_and_ise_recomputed_from_it(mode, tmp_path):
    vbus, port, bus = make_rig()
    summary = run(bus, port, tmp_path, mode)
    assert summary["stop_reason"] == "completed" and summary["fault"] is None
    assert summary["cycles"] == summary["planned_cycles"] == 32
    data = assert_log_intact(tmp_path, summary)
    assert all(np.all(np.isfinite(column)) for column in data.values())
    error = joints(data, "ref_pos") - joints(data, "pos")
    np.testing.assert_array_equal(joints(data, "err"), error)
    np.testing.assert_allclose(summary["ise"], np.sum(error ** 2, axis=0) / 16.0, rtol=1e-12)
    assert all(x > 0 for x in summary["ise"])
    # Measured positions are the servos' counts; the schedule is 16 Hz on the virtual clock.
    np.testing.assert_array_equal(joints(data, "pos"),
                                  (joints(data, "counts") - 512) * ct.RAD_PER_COUNT)
    np.testing.assert_allclose(np.diff(data["t_s"] - data["late_s"]), 1 / 16.0, atol=1e-12)
    assert summary["overruns"] == 0 and summary["packets_per_cycle"] == 5.0
    assert summary["loop_bus_stats"]["transactions"] == 4 * summary["cycles"]
    assert summary["torque_off"] == {"1": True, "2": True, "3": True, "4": True}
    assert torque_bytes(vbus) == [0, 0, 0, 0]


def test_dropped_and_corrupted_replies_are_retried_and_the_run_completes(tmp_path):
    vbus, port, bus = make_rig(faults=Faults(drop=0.01, corrupt=0.01, seed=3))
    summary = run(bus, port, tmp_path, "nn", duration_s=4.0)
    assert summary["stop_reason"] == "completed" and summary["cycles"] == 64
    data = assert_log_intact(tmp_path, summary)
    stats = summary["loop_bus_stats"]
    assert stats["retries"] > 0 and stats["timeouts"] + stats["checksum_errors"] > 0
    assert data["retries"].sum() == stats["retries"]
    assert data["timeouts"].sum() == stats["timeouts"]
    assert data["failures"].sum() == stats["failures"] == sum(summary["stale_samples"])


def test_fixed_rate_schedule_counts_overruns_without_drift(tmp_path):
    # One READ: 8-byte request, 20 us turnaround + the factory 500 us return delay, 12-byte
    # reply, then the USB latency: 0.72 ms + latency. The 20-byte SYNC_WRITE (0.2 ms) is
    # queued on the wire and write() returns. At 50 Hz (20 ms) a 4 ms latency fits (18.88 ms);
    # with 5 ms (22.88 ms) every cycle overruns, the next starts at once behind the SYNC_WRITE
    # and starts 3.08 ms later than the one before (nothing is skipped).
    vbus, port, bus = make_rig(timing=Timing(usb_latency_s=4e-3), timeout_s=0.01)
    summary = run(bus, port, tmp_path, "open", duration_s=0.5, rate_hz=50.0)
    data = load_samples(tmp_path / CSV_NAME)
    assert summary["overruns"] == 0
    np.testing.assert_allclose(data["t_s"], np.arange(25) / 50.0, atol=1e-9)
    np.testing.assert_allclose(data["cycle_s"], 4 * (0.72e-3 + 4e-3), rtol=0, atol=1e-9)
    vbus, port, bus = make_rig(timing=Timing(usb_latency_s=5e-3), timeout_s=0.01)
    summary = run(bus, port, tmp_path, "open", duration_s=0.5, rate_hz=50.0)
    data = load_samples(tmp_path / CSV_NAME)
    assert summary["overruns"] == summary["cycles"] == 25
    late_step = np.diff(data["late_s"])  # cycle 0 has no SYNC_WRITE ahead of it
    np.testing.assert_allclose(late_step, [4 * 5.72e-3 - 20e-3] + [4 * 5.72e-3 + 0.2e-3 - 20e-3]
                               * 23, rtol=0, atol=1e-9)


# --- safety -------------------------------------------------------------------------------------


def test_goal_equals_present_is_written_before_torque_enable(tmp_path):
    vbus, port, bus = make_rig()
    present = [s.get("present_position") for s in vbus.servos]
    run(bus, port, tmp_path, "nn", duration_s=0.25)
    sent = packets(bytes(port.written))
    enable = next(i for i, pk in enumerate(sent) if pk.code == p.Instruction.SYNC_WRITE
                  and pk.params[0] == 24 and pk.params[3] == 1)
    writes = [pk for pk in sent[:enable] if pk.code in (p.Instruction.WRITE,
                                                        p.Instruction.SYNC_WRITE)]
    goal_writes = [pk for pk in writes if pk.params[0] == 30]
    assert len(goal_writes) == 1
    expected = p.build_sync_write(30, {i: c.to_bytes(2, "little") for i, c in zip(IDS, present)})
    assert goal_writes[0].encode() == expected
    assert {pk.params[0] for pk in writes} == {30, 34}  # goal, then torque limit 1023
    off = p.build_write(p.BROADCAST_ID, 24, b"\x00")  # twice at the end, then read back
    assert [pk.encode() for pk in sent[-6:-4]] == [off, off]
    # The start-up reads (model, EEPROM, position, write read-backs) come first.
    reads = [pk for pk in sent[:enable] if pk.code == p.Instruction.READ]
    assert len(reads) == 4 * 4 and not any(pk.code == p.Instruction.WRITE for pk in sent[:enable])


def test_arm_outside_the_software_range_refuses_to_start_without_torque(tmp_path):
    q0 = np.radians([40.0, 10.0, -40.0, 0.0])
    vbus, port, bus = make_rig(q0=q0)
    summary = run(bus, port, tmp_path, "nn", joint_range_rad=((0.0, 0.5),) * 4)
    assert summary["stop_reason"] == "startup" and "joint 1 (servo 1)" in summary["fault"]
    sent = packets(bytes(port.written))
    assert not any(pk.code == p.Instruction.SYNC_WRITE for pk in sent)
    assert torque_bytes(vbus) == [0, 0, 0, 0] and summary["cycles"] == 0
    assert_log_intact(tmp_path, summary)


@pytest.mark.parametrize("setup, message", [
    (lambda vbus: vbus.servo(2).set("model_number", 29), "servo 2 reports model number 29"),
    (lambda vbus: (vbus.servo(3).set("cw_angle_limit", 0), vbus.servo(3).set("ccw_angle_limit", 0)),
     "servo 3 is in wheel mode"),
    (lambda vbus: vbus.servo(4).set("cw_angle_limit", 600), "joint 4 (servo 4) is at 512"),
])
def test_wrong_servo_or_mode_refuses_to_start_without_torque(setup, message, tmp_path):
    vbus, port, bus = make_rig()
    setup(vbus)
    summary = run(bus, port, tmp_path, "nn")
    assert summary["stop_reason"] == "startup" and message in summary["fault"]
    assert torque_bytes(vbus) == [0, 0, 0, 0] and summary["cycles"] == 0
    assert not any(pk.code == p.Instruction.SYNC_WRITE and pk.params[0] == 24 and pk.params[3]
                   for pk in packets(bytes(port.written)))


def test_non_finite_command_stops_before_it_is_written(tmp_path):
    from jaxuvms.control.bench import BenchCommand
    from jaxuvms.hardware.loop import JittedCompensator

    def step(params, k, measurement, reference):  # NaN from sample 5 on
        goal = np.where(k >= 5, np.nan, reference.position)
        return k + 1, BenchCommand(goal, np.ones(4))

    broken = JittedCompensator("broken", step, None, 0, np.dtype(np.float64))
    vbus, port, bus = make_rig()
    summary = run_loop(bus, LoopConfig(mode="open", duration_s=1.0), tmp_path,
                       controller=broken, clock=port.clock, sleep=port.advance)
    assert summary["stop_reason"] == "command" and "non-finite" in summary["fault"]
    assert summary["cycles"] == 5 and port.goal_writes == 1 + 5
    assert torque_bytes(vbus) == [0, 0, 0, 0]


def test_goals_are_clipped_to_the_software_range(tmp_path):
    vbus, port, bus = make_rig()
    high = math.radians(42.0)  # joint 1 goes from 40 to 90 deg
    summary = run(bus, port, tmp_path, "open", duration_s=2.5,
                  joint_range_rad=((-2.5, high),) + ((-2.5, 2.5),) * 3)
    assert summary["stop_reason"] == "completed"
    data = load_samples(tmp_path / CSV_NAME)
    top = math.floor(512 + high / ct.RAD_PER_COUNT)
    assert data["goal_counts_1"].max() == top and summary["clipped_writes"][0] > 0
    clipped = data["clipped_1"] == 1
    assert np.all(data["cmd_goal_1"][clipped] > high)
    assert summary["clipped_writes"] == [int(joints(data, "clipped")[:, j].sum()) for j in range(4)]


def test_a_joint_pushed_beyond_its_range_stops_the_run(tmp_path):
    vbus = None

    def push():
        plant = vbus.plant
        plant.state = bench_arm.BenchState(plant.state.q.at[1].set(2.0), plant.state.dq)

    vbus, port, bus = make_rig(actions={10: push})
    summary = run(bus, port, tmp_path, "pid", joint_range_rad=((-2.5, 2.5),) + ((-1.0, 1.0),) * 3)
    assert summary["stop_reason"] == "joint_limit" and "joint 2" in summary["fault"]
    assert summary["cycles"] == 10
    assert torque_bytes(vbus) == [0, 0, 0, 0]
    assert_log_intact(tmp_path, summary)


@pytest.mark.parametrize("flag", [p.ErrorFlag.OVERLOAD, p.ErrorFlag.ANGLE_LIMIT])
def test_servo_error_bit_stops_with_torque_off_and_log_intact(flag, tmp_path):
    vbus = None

    def fail():
        vbus.servo(3).forced_errors = flag

    vbus, port, bus = make_rig(actions={20: fail})
    summary = run(bus, port, tmp_path, "nn")
    assert summary["stop_reason"] == "servo_error" and summary["fault_flags"] == [flag.name]
    assert summary["cycles"] == 20  # the error came with cycle 20's READ of servo 3
    assert torque_bytes(vbus) == [0, 0, 0, 0]
    assert_log_intact(tmp_path, summary)


def test_port_that_stops_answering_stops_after_the_failure_budget(tmp_path):
    vbus = None

    def lose_replies():  # the servos still hear the host, nothing comes back
        vbus.faults = Faults(drop=1.0)

    vbus, port, bus = make_rig(actions={12: lose_replies})
    summary = run(bus, port, tmp_path, "nn", max_failed_cycles=2)
    assert summary["stop_reason"] == "communication"
    assert summary["cycles"] == 12 + 2  # two stale cycles logged, the third one stops
    data = assert_log_intact(tmp_path, summary)
    assert np.all(joints(data, "stale")[12:] == 1) and np.all(joints(data, "stale")[:12] == 0)
    np.testing.assert_array_equal(joints(data, "counts")[12:], joints(data, "counts")[[11, 11]])
    assert torque_bytes(vbus) == [0, 0, 0, 0]  # the broadcast torque-off was heard ...
    assert summary["torque_off"] == {str(i): False for i in IDS}  # ... but not confirmed


def test_servo_unplugged_from_the_data_line_is_reported_not_confirmed(tmp_path):
    vbus = None

    def unplug():
        vbus.servo(2).silent = True

    vbus, port, bus = make_rig(actions={5: unplug})
    summary = run(bus, port, tmp_path, "open")
    assert summary["stop_reason"] == "communication" and summary["cycles"] == 5 + 3
    assert summary["stale_samples"] == [0, 3, 0, 0]
    assert torque_bytes(vbus) == [0, 1, 0, 0]  # a deaf servo keeps its torque
    assert summary["torque_off"] == {"1": True, "2": False, "3": True, "4": True}


def test_stop_request_and_keyboard_interrupt_end_with_torque_off(tmp_path):
    stop = threading.Event()
    vbus, port, bus = make_rig(actions={9: stop.set})
    cfg = LoopConfig(mode="torque", duration_s=3.0)
    summary = run_loop(bus, cfg, tmp_path, controller=controller("torque"), clock=port.clock,
                       sleep=port.advance, stop=stop)
    assert summary["stop_reason"] == "interrupted" and summary["cycles"] == 9
    assert torque_bytes(vbus) == [0, 0, 0, 0] and all(summary["torque_off"].values())
    assert_log_intact(tmp_path, summary)

    def interrupt_next_read():
        original = port.read

        def read(size=1):
            port.read = original
            raise KeyboardInterrupt
        port.read = read

    vbus, port, bus = make_rig(actions={4: interrupt_next_read})
    summary = run(bus, port, tmp_path, "pid")
    assert summary["stop_reason"] == "interrupted" and summary["cycles"] == 4
    assert torque_bytes(vbus) == [0, 0, 0, 0] and all(summary["torque_off"].values())
    assert_log_intact(tmp_path, summary)


def test_second_interrupt_during_torque_off_still_closes_the_log_and_writes_the_summary(
        tmp_path):
    port = None
    torque_off = p.build_write(p.BROADCAST_ID, 24, b"\x00")

    def interrupt_twice():
        original = port.write

        def write(data):
            if bytes(data) == torque_off:
                raise KeyboardInterrupt  # the second Ctrl-C, during the shutdown
            return original(data)
        port.write = write
        raise KeyboardInterrupt  # the first one, inside cycle 5's SYNC_WRITE

    vbus, port, bus = make_rig(actions={6: interrupt_twice})
    summary = run(bus, port, tmp_path, "nn")
    assert summary["stop_reason"] == "interrupted" and summary["cycles"] == 5
    assert summary["torque_off_error"].startswith("KeyboardInterrupt")
    assert_log_intact(tmp_path, summary)


def test_position_and_speed_only_reads_four_bytes(tmp_path):
    vbus, port, bus = make_rig()
    summary = run(bus, port, tmp_path, "open", duration_s=0.5, read_load=False)
    assert summary["stop_reason"] == "completed"
    reads = [pk for pk in packets(bytes(port.written))[-(6 + 4 * 5):-6]
             if pk.code == p.Instruction.READ]
    assert {bytes(pk.params) for pk in reads} == {bytes((36, 4))}
    data = load_samples(tmp_path / CSV_NAME)
    assert list(data) == csv_columns(read_load=False) and "load_1" not in data


def test_bad_configuration_names_the_option_and_range():
    cases = [("rate", dict(rate_hz=0.0)), ("mode", dict(mode="fuzzy")),
             ("ids: servo ID", dict(servo_ids=(1, 2, 3, 254))), ("ids", dict(servo_ids=(1, 2))),
             ("duration", dict(duration_s=-1.0)),
             (r"duration = inf s is out of range; allowed \(0, 3600\] s",
              dict(duration_s=math.inf)),
             (r"duration = 1e\+12 s is out of range", dict(duration_s=1e12)),
             (r"excitation = 'chirp' is unknown; allowed trajectory, steps",
              dict(excitation="chirp"))]
    for match, kwargs in cases:
        with pytest.raises(ValueError, match=match):
            LoopConfig(**kwargs).validate()


# --- parity with the simulated bench ------------------------------------------------------------


@pytest.mark.parametrize("mode", [pytest.param(m, marks=[] if m == "nn" else pytest.mark.slow)
                                  for m in MODES])
def test_loop_commands_equal_the_simulated_bench_and_the_direct_step(mode, tmp_path):
    """At 8 Hz with instant replies the virtual bus advances the arm in exactly the 1 ms
    substeps ``studies.bench`` uses, so the whole closed loop must reproduce the simulated bench:
    same measured counts, same commands, same ISE. (The other modes are marked slow only for
    the cost of compiling the simulated bench once more each.)"""
    rate, duration = 8.0, 2.0
    params = bench_sim.VARIANTS[mode][1](rate, None)
    sim = jax.device_get(bench_sim.simulate(bench_arm.seed_bench(), [(mode, params)], duration,
                                            rate))
    vbus, port, bus = make_rig(timing=None, rate_hz=rate)
    summary = run(bus, port, tmp_path, mode, duration_s=duration, rate_hz=rate)
    data = load_samples(tmp_path / CSV_NAME)
    assert len(data["k"]) == 16
    np.testing.assert_array_equal(joints(data, "pos"), sim["measured"][:, 0])
    goal = np.clip(joints(data, "cmd_goal"), bench_arm.counts_to_rad(0.0),
                   bench_arm.counts_to_rad(1023.0))
    np.testing.assert_allclose(goal, sim["goal"][:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(joints(data, "cmd_torque"), sim["torque_limit"][:, 0], rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(summary["ise"], sim["ise"][0], rtol=1e-12)
    goals, torques = replay(mode, params, data)
    np.testing.assert_array_equal(goals, joints(data, "cmd_goal"))
    np.testing.assert_array_equal(torques, joints(data, "cmd_torque"))


def replay(mode, params, data):
    """``jax.jit(compensator(mode).step)`` from ``init(params)`` over the logged
    measurements."""
    step = jax.jit(compensator(mode).step)
    state = compensator(mode).init(params)
    goals, torques = [], []
    for k in range(len(data["k"])):
        m = BenchMeasurement(joints(data, "pos")[k], joints(data, "vel")[k])
        r = BenchReference(joints(data, "ref_pos")[k], joints(data, "ref_vel")[k])
        state, command = step(params, state, m, r)
        goals.append(np.asarray(command.goal))
        torques.append(np.asarray(command.torque_limit))
    return np.array(goals), np.array(torques)


@pytest.mark.parametrize("mode", MODES)
def test_loop_commands_equal_the_step_replayed_on_the_logged_measurements(mode, tmp_path):
    """On the realistic bus (1 ms USB latency, 16 Hz, 1% dropped replies so some samples are
    held): the logged commands are the jitted step's, sample by sample, from ``init``."""
    vbus, port, bus = make_rig(faults=Faults(drop=0.01, seed=1))
    run(bus, port, tmp_path, mode, duration_s=1.0)
    data = load_samples(tmp_path / CSV_NAME)
    goals, torques = replay(mode, controller(mode).params, data)
    np.testing.assert_array_equal(goals, joints(data, "cmd_goal"))
    np.testing.assert_array_equal(torques, joints(data, "cmd_torque"))


@pytest.mark.parametrize("mode", MODES)
def test_compiled_step_equals_the_jitted_law_with_its_own_and_other_parameters(mode, rng):
    """The loop's packed, ahead-of-time compiled step against ``jax.jit(compensator(mode).step)``
    bit for bit over 20 samples: with the parameters it was compiled with and with another set
    of the same structure (packed on the call), both from the packed ``init`` of its own."""
    c = controller(mode)
    step = jax.jit(compensator(mode).step)
    for params in (c.params, jax.tree_util.tree_map(lambda x: 1.1 * x, c.params)):
        state, packed = compensator(mode).init(c.params), c.initial_state
        for k in range(20):
            position = rng.uniform(-1.0, 1.0, 4)
            m = BenchMeasurement(position, rng.normal(0.0, 0.5, 4))
            r = BenchReference(position + rng.normal(0.0, 0.05, 4), rng.normal(0.0, 0.5, 4))
            state, expected = step(params, state, m, r)
            packed, command = c.step(params, packed, m, r)
            np.testing.assert_array_equal(command.goal, expected.goal)
            np.testing.assert_array_equal(command.torque_limit, expected.torque_limit)


def test_compiled_step_refuses_another_dtype_or_shape():
    """The loop's step is compiled once: a float32 measurement into the float64 step, or a
    measurement of three joints, raises instead of being cast or recompiled inside the loop."""
    c = controller("nn")
    zeros = np.zeros(4)
    with pytest.raises(TypeError, match="float32"):
        c.step(c.params, c.initial_state, BenchMeasurement(zeros.astype(np.float32), zeros),
               BenchReference(zeros, zeros))
    with pytest.raises(TypeError):
        c.step(c.params, c.initial_state, BenchMeasurement(zeros[:3], zeros),
               BenchReference(zeros, zeros))
    state, command = c.step(c.params, c.initial_state, BenchMeasurement(zeros, zeros),
                            BenchReference(zeros, zeros))
    assert state.shape == c.initial_state.shape and command.goal.shape == (4,)


# --- command line -------------------------------------------------------------------------------


def hardware_parser():
    import argparse

    from jaxuvms.hardware.cli import add_hardware_parser

    parser = argparse.ArgumentParser(prog="jaxuvms")
    add_hardware_parser(parser.add_subparsers(dest="command", required=True))
    return parser


@pytest.mark.parametrize("argv, message", [
    (["--emulate", "--rate", "0"], "argument --rate: must be > 0 Hz, got 0"),
    (["--emulate", "--rate", "-16"], "argument --rate: must be > 0 Hz"),
    (["--emulate", "--mode", "fuzzy"], "argument --mode: invalid choice: 'fuzzy'"),
    (["--port", "/dev/ttyUSB0", "--ids", "1", "2", "3", "300"],
     "argument --ids: must be in [0, 253], got 300"),
    (["--emulate", "--duration", "0"], "argument --duration: must be in (0, 3600] s, got 0"),
    (["--emulate", "--duration", "inf"],
     "argument --duration: must be a number in (0, 3600] s, got inf"),
    (["--emulate", "--duration", "1e12"], "argument --duration: must be in (0, 3600] s"),
    (["--emulate", "--rate", "1e9", "--duration", "0.001"],
     "argument --rate: must be <= 1000 Hz at --baudrate 1000000 in mode nn, got 1e+09: a "
     "cycle puts 100 bytes on the wire"),
    (["--emulate", "--rate", "nan"], "argument --rate: must be a number > 0 Hz, got nan"),
    (["--emulate", "--mode", "torque", "--rate", "900"],
     "argument --rate: must be <= 862.1 Hz at --baudrate 1000000 in mode torque"),
    (["--emulate", "--baudrate", "9600"], "argument --rate: must be <= 9.6 Hz at --baudrate "
                                          "9600 in mode nn, got 16"),
    (["--emulate", "--baudrate", "2e6"], "argument --baudrate: must be an integer in [7843, "
                                         "1000000] bps, got '2e6'"),
    (["--emulate", "--baudrate", "700000"], "argument --baudrate: baud rate = 700000 bps cannot "
                                            "be set: the nearest register value 2 gives 666667"),
    (["--emulate", "--timeout-ms", "inf"], "argument --timeout-ms: must be a number in (0, "
                                           "1000] ms, got inf"),
    (["--emulate", "--retries", "-1"], "argument --retries: must be in [0, 10], got -1"),
    (["--emulate", "--max-failed-cycles", "1e9"], "argument --max-failed-cycles: must be an "
                                                  "integer in [0, 10000]"),
    (["--emulate", "--emulate-usb-latency-ms", "-1"],
     "argument --emulate-usb-latency-ms: must be in [0, 1000] ms, got -1"),
    (["--emulate", "--joint-range-deg", "nan", "10"], "argument --joint-range-deg: must be a "
                                                      "number"),
    ([], "one of the arguments --port --emulate is required"),
    (["--emulate", "--joint-range-deg", "10", "-10"], "joint 1 range 10 -10 deg is out of range"),
])
def test_cli_rejects_bad_input_naming_the_option_and_range(argv, message, capsys):
    parser = hardware_parser()
    with pytest.raises(SystemExit) as exit_info:
        args = parser.parse_args(["hardware"] + argv)
        args.func(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_modes_are_the_compensator_modes():
    from jaxuvms.hardware import cli, loop

    assert cli.MODES == MODES
    assert cli.MAX_DURATION_S == loop.MAX_DURATION_S
    assert cli.EXCITATIONS == loop.EXCITATIONS


def test_steps_excitation_holds_levels_near_the_trajectory_start(tmp_path):
    """``--excitation steps``: levels held STEP_DWELL_S (8 samples at 16 Hz) within
    STEP_AMPLITUDE_RAD of Sec. 5.5.1's q_s, every joint stepping at each level change, zero
    reference velocity, the same table every time; the open loop writes it as the goals."""
    from jaxuvms.control.bench import bench_reference
    from jaxuvms.hardware import loop

    ref = loop.reference_table(20, 16.0, np.float64, "steps")
    start = np.asarray(bench_reference(0, 16.0).position)
    levels = ref.position[::8]
    assert np.all(ref.position == np.repeat(levels, 8, axis=0)[:20])
    assert np.all(np.abs(levels - start) <= loop.STEP_AMPLITUDE_RAD)
    assert np.all(np.abs(np.diff(levels, axis=0)) > 0) and np.all(ref.velocity == 0)
    assert np.array_equal(ref.position, loop.step_reference(20, 16.0, np.float64).position)
    vbus, port, bus = make_rig()
    summary = run(bus, port, tmp_path, "open", duration_s=1.25, excitation="steps")
    assert summary["stop_reason"] == "completed" and summary["config"]["excitation"] == "steps"
    data = load_samples(tmp_path / CSV_NAME)
    np.testing.assert_array_equal(joints(data, "ref_pos"), ref.position)


def test_rate_bound_is_the_wire_time_of_the_cycle_traffic(tmp_path):
    """cycle_bytes counts what the loop really sends and receives: 5 packets a cycle, whose
    bytes (both ways) are the virtual port's."""
    from jaxuvms.hardware.loop import cycle_bytes, max_rate_hz

    for mode in ("open", "torque"):
        vbus, port, bus = make_rig()
        summary = run(bus, port, tmp_path, mode, duration_s=0.5)
        sent = len(port.written)
        run(bus, port, tmp_path, mode, duration_s=1.0)
        per_cycle_sent = (len(port.written) - 2 * sent) / 8  # 8 more cycles, same start-up
        reads = 4 * (len(p.build_read(1, 36, 6)))
        assert per_cycle_sent == cycle_bytes(mode) - 4 * 12 == reads + (20 if mode == "open"
                                                                         else 36)
        assert summary["packets_per_cycle"] == 5.0
    assert max_rate_hz(1_000_000, "nn") == 1000.0
    assert cycle_bytes("nn", read_load=False) == 92


def test_bad_port_is_a_usage_error_with_status_2(tmp_path, capsys):
    from jaxuvms.cli import main

    missing = tmp_path / "no-such-port"
    assert main(["hardware", "--port", str(missing), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxuvms hardware: error: --port: cannot open "
                                               f"{missing}: ")


def test_cli_started_with_sigint_ignored_stops_on_ctrl_c_while_compiling(tmp_path):
    """As a shell starts a background job (SIGINT ignored, inherited): the stop handler is
    installed before JAX loads and the step compiles, so a Ctrl-C then still stops the run
    before any servo is set up, with torque off confirmed and status 0. (Against first-order
    servos on a pty served from here: the port path of the CLI, and no arm to compile.)"""
    import os
    import signal
    import subprocess
    import sys

    from jaxuvms.hardware.virtual import FirstOrderServoPlant, PtyServer

    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
            "from jaxuvms.cli import main; sys.exit(main(sys.argv[1:]))")
    server = PtyServer(VirtualBus(IDS, plant=FirstOrderServoPlant([648, 546, 376, 512])))
    with server:
        proc = subprocess.Popen([sys.executable, "-c", code, "hardware", "--port",
                                 server.port_name, "--out", str(tmp_path)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
        try:
            assert "compiling the compensator step" in proc.stdout.readline()
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=120)
        finally:
            proc.kill()
        assert [s.get("torque_enable") for s in server.bus.servos] == [0, 0, 0, 0]
    assert proc.returncode == 0, err
    assert "interrupted after 0/320 cycles" in out
    summary = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert summary["stop_reason"] == "interrupted" and summary["servos"] is None
    assert summary["torque_off"] == {"1": True, "2": True, "3": True, "4": True}


def test_cli_emulate_runs_the_loop_on_the_simulated_arm(tmp_path, capsys):
    parser = hardware_parser()
    args = parser.parse_args(["hardware", "--emulate", "--mode", "pid", "--duration", "2",
                              "--out", str(tmp_path), "--timeout-ms", "5"])
    assert args.func(args) == 0
    summary = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert summary["stop_reason"] == "completed" and summary["cycles"] == 32
    assert summary["packets_per_cycle"] == 5.0 and summary["overruns"] == 0
    assert summary["servos"]["initial_positions"] == [648, 546, 376, 512]  # q_s of Sec. 5.5.1
    assert summary["torque_off"] == {"1": True, "2": True, "3": True, "4": True}
    assert len(load_samples(tmp_path / CSV_NAME)["k"]) == 32
    printed = capsys.readouterr().out
    assert "completed after 32/32 cycles" in printed
    assert "\n".join(f"  servo {i}: torque off confirmed" for i in IDS) in printed
    assert f"wrote {tmp_path / CSV_NAME} (32 samples)" in printed


def test_loop_through_a_pty_and_pyserial_in_real_time(tmp_path):
    """The real transport: pyserial on a pseudo-terminal, the monotonic clock and real
    sleeping. The servos behind it are the cheap first-order model (the emulator thread must
    keep up with real time; the arm costs several times more per tick), and a generous
    failure budget keeps a loaded machine from failing the run."""
    from jaxuvms.hardware.bus import open_serial
    from jaxuvms.hardware.virtual import FirstOrderServoPlant, PtyServer

    plant = FirstOrderServoPlant([648, 546, 376, 512])
    server = PtyServer(VirtualBus(IDS, plant=plant, timing=Timing(usb_latency_s=1e-3)))
    with server, ServoBus(open_serial(server.port_name)) as bus:
        summary = run_loop(bus, LoopConfig(mode="nn", duration_s=1.0, max_failed_cycles=10),
                           tmp_path, controller=controller("nn"))
    assert summary["stop_reason"] == "completed" and summary["cycles"] == 16
    assert summary["loop_bus_stats"]["packets_sent"] == (
        5 * 16 + summary["loop_bus_stats"]["retries"])
    assert summary["torque_off"] == {"1": True, "2": True, "3": True, "4": True}
    assert [s.get("torque_enable") for s in server.bus.servos] == [0, 0, 0, 0]
    data = load_samples(tmp_path / CSV_NAME)
    scheduled = data["t_s"] - data["late_s"]
    np.testing.assert_allclose(np.diff(scheduled), 1 / 16, atol=1e-6)  # monotonic, no drift
    assert np.all(data["late_s"] >= 0) and 15 / 16 <= data["t_s"][-1] < 1.5
