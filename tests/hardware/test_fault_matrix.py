"""The hardware loop under faults, case by case (issue 17's fault matrix).

Each case runs what ``jaxuvms hardware`` runs after parsing (:func:`run_and_report`: the loop,
then the printed outcome and the exit status) on four virtual AX-12A backed by the simulated
arm, on the virtual clock, 30 cycles at 100 Hz; a fault is injected before the start or when
the n-th goal SYNC_WRITE has been sent (n = 0 is the start-up goal = present write, so n = 10
makes cycle 10 the first to meet it). For each: the exit status, the message, torque off per
servo (confirmed, or reported NOT confirmed with the reason, against the virtual servos'
Torque Enable byte), and every sample up to the fault on disk. The outcomes are README's
"What happens when ..." table.
"""

import builtins
import errno
import io
import json
import os
import termios
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pytest
import serial

from jaxuvms.hardware import loop
from jaxuvms.hardware import protocol as p
from jaxuvms.hardware.cli import run_and_report
from jaxuvms.hardware.loop import CSV_NAME, SUMMARY_NAME, LoopConfig, csv_columns, load_samples
from jaxuvms.hardware.virtual import Faults

from .test_loop import IDS, controller, make_rig, packets, torque_bytes

RATE, DURATION, CYCLES = 100.0, 0.3, 30
CONFIRMED = "torque off confirmed"
NOT_CONFIRMED = "torque off NOT confirmed"


def unplug(error: BaseException):
    """The adapter pulled out: every port call raises ``error`` from then on."""
    def action(vbus, port):
        def dead(*args, **kwargs):
            raise error
        port.write = port.read = port.reset_input_buffer = dead
    return action


def set_faults(**faults):
    def action(vbus, port):
        vbus.faults = Faults(seed=5, **faults)
    return action


def servo_error(servo_id: int, flag: p.ErrorFlag):
    def action(vbus, port):
        vbus.servo(servo_id).forced_errors = flag
    return action


@dataclass
class Case:
    setup: Callable | None = None  # (vbus, port) before the run
    at: dict = field(default_factory=dict)  # goal SYNC_WRITE number -> (vbus, port) action
    faults: Faults | None = None
    status: int = 0
    reason: str = "completed"
    message: str = ""  # in the printed output
    cycles: int = CYCLES  # samples logged (all of them on disk)
    confirmed: bool = True  # torque off confirmed on every servo (else on none)
    detail: str = ""  # in every servo's torque-off line
    flagged: tuple[str, str] | None = None  # (servo, flag): its confirmation names the flag
    enabled: bool = True  # was torque ever enabled (else the servos were never armed)


CASES = {
    "dropped replies (5%)": Case(faults=Faults(drop=0.05, seed=3)),
    "corrupted replies (5%)": Case(faults=Faults(corrupt=0.05, seed=3)),
    "delayed replies (5%, 50 ms)": Case(faults=Faults(delay=0.05, seed=3)),
    "every reply dropped from cycle 10": Case(
        at={10: set_faults(drop=1.0)}, status=1, reason="communication", cycles=13,
        message="READs failed in 4 consecutive cycles (budget 3), the last at cycle 13",
        confirmed=False, detail="no status packet for READ within 5.0 ms"),
    "every reply corrupted from cycle 10": Case(
        at={10: set_faults(corrupt=1.0)}, status=1, reason="communication", cycles=13,
        message="READs failed in 4 consecutive cycles", confirmed=False),
    "every reply 50 ms late from cycle 10": Case(
        at={10: set_faults(delay=1.0)}, status=1, reason="communication", cycles=13,
        message="READs failed in 4 consecutive cycles", confirmed=False),
    "port unplugged (termios.error)": Case(
        at={7: unplug(termios.error(5, "Input/output error"))},
        status=1, reason="port_failure", cycles=7,
        message="the port failed: termios.error: Input/output error (errno 5)",
        confirmed=False, detail="the port failed: termios.error"),
    "port unplugged (SerialException)": Case(
        at={7: unplug(serial.SerialException("device reports readiness to read but returned "
                                             "no data"))},
        status=1, reason="port_failure", cycles=7,
        message="the port failed: SerialException: device reports readiness",
        confirmed=False, detail="the port failed: SerialException"),
    "port unplugged (OSError EIO)": Case(
        at={7: unplug(OSError(errno.EIO, "Input/output error"))},
        status=1, reason="port_failure", cycles=7,
        message="the port failed: OSError: Input/output error (errno 5)",
        confirmed=False, detail="the port failed: OSError"),
    **{f"servo 2 {flag.name} at start": Case(
        setup=servo_error(2, flag), status=1, reason="servo_error", cycles=0,
        message=f"servo 2 reported {flag.name}", flagged=("2", flag.name), enabled=False)
       for flag in (p.ErrorFlag.OVERLOAD, p.ErrorFlag.OVERHEATING, p.ErrorFlag.INPUT_VOLTAGE)},
    **{f"servo 3 {flag.name} from cycle 10": Case(
        at={10: servo_error(3, flag)}, status=1, reason="servo_error", cycles=10,
        message=f"servo 3 reported {flag.name}", flagged=("3", flag.name))
       for flag in (p.ErrorFlag.OVERLOAD, p.ErrorFlag.OVERHEATING, p.ErrorFlag.INPUT_VOLTAGE,
                    p.ErrorFlag.ANGLE_LIMIT)},
}


@pytest.mark.parametrize("name", list(CASES))
def test_fault_matrix(name, tmp_path, capsys):
    case = CASES[name]
    rig = {}
    actions = {n: (lambda action=action: action(rig["vbus"], rig["port"]))
               for n, action in case.at.items()}
    rig["vbus"], rig["port"], bus = make_rig(faults=case.faults, rate_hz=RATE, actions=actions)
    vbus, port = rig["vbus"], rig["port"]
    if case.setup is not None:
        case.setup(vbus, port)
    status = run_and_report(bus, LoopConfig(mode="nn", rate_hz=RATE, duration_s=DURATION),
                            tmp_path, controller=controller("nn", RATE), clock=port.clock,
                            sleep=port.advance)
    out = capsys.readouterr()
    printed = out.out + out.err
    assert status == case.status, printed
    summary = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert summary["stop_reason"] == case.reason, printed
    assert case.message in printed and (not case.message or case.message in summary["fault"])
    if case.status:
        assert f"jaxuvms hardware: fault: {summary['fault']}" in out.err
    # every sample up to the fault is on disk, complete, and said so
    data = load_samples(tmp_path / CSV_NAME)
    assert list(data) == csv_columns()
    np.testing.assert_array_equal(data["k"], np.arange(case.cycles))
    assert summary["cycles"] == case.cycles
    assert f"wrote {tmp_path / CSV_NAME} ({case.cycles} samples)" in out.out
    assert f"wrote {tmp_path / SUMMARY_NAME}" in out.out
    # torque off: what the summary says is what the servos hold
    details = summary["torque_off_detail"]
    for i, byte in zip(IDS, torque_bytes(vbus)):
        line = f"servo {i}: {details[str(i)]}"
        assert line in (out.out if summary["torque_off"][str(i)] else out.err)
        assert case.detail in details[str(i)]
        if summary["torque_off"][str(i)]:
            assert byte == 0 and details[str(i)].startswith(CONFIRMED)
        else:
            assert details[str(i)].startswith(NOT_CONFIRMED)
    assert summary["torque_off"] == {str(i): case.confirmed for i in IDS}, details
    if case.reason == "port_failure":  # the servos heard nothing more: torque stays as it was
        assert torque_bytes(vbus) == [1, 1, 1, 1]
    else:  # the broadcast torque-off was heard, confirmed or not
        assert torque_bytes(vbus) == [0, 0, 0, 0]
    enabled = [pk for pk in packets(bytes(port.written)) if pk.code == p.Instruction.SYNC_WRITE
               and pk.params[0] == 24 and pk.params[3] == 1]
    assert bool(enabled) == case.enabled
    if case.flagged is not None:  # the faulting servo's status carried the bit: confirmed
        servo, flag = case.flagged
        assert details[servo] == f"{CONFIRMED} (servo reports {flag})"


# --- the log: a full disk, an unwritable folder -------------------------------------------------


class FullDisk:
    """``open`` for jaxuvms.hardware.loop on a disk with ``free`` bytes left: writes land until
    the space is gone, then the raw write fails with ENOSPC, as a real full disk does (a
    partial row may reach the file first)."""

    def __init__(self, free: int):
        self.free = free

    def __call__(self, path, mode="r", **kwargs):
        if "w" not in mode:
            return builtins.open(path, mode, **kwargs)
        raw = _Budgeted(builtins.open(path, "wb", buffering=0), self)
        return io.TextIOWrapper(io.BufferedWriter(raw), newline=kwargs.get("newline"))


class _Budgeted(io.RawIOBase):
    def __init__(self, file, disk: FullDisk):
        self.file, self.disk = file, disk

    def writable(self):
        return True

    def write(self, data):
        n = min(len(data), self.disk.free)
        if n == 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.disk.free -= n
        return self.file.write(bytes(data[:n]))

    def close(self):
        self.file.close()
        super().close()


def run_cli_loop(tmp_path, vbus_port_bus):
    vbus, port, bus = vbus_port_bus
    return run_and_report(bus, LoopConfig(mode="nn", rate_hz=RATE, duration_s=DURATION),
                          tmp_path, controller=controller("nn", RATE), clock=port.clock,
                          sleep=port.advance)


def test_disk_full_mid_run_keeps_every_complete_sample_and_says_what_was_not_written(
        tmp_path, monkeypatch, capsys):
    header = len(",".join(csv_columns())) + 2
    monkeypatch.setattr(loop, "open", FullDisk(free=header + 10_000), raising=False)
    rig = make_rig(rate_hz=RATE)
    assert run_cli_loop(tmp_path, rig) == 1
    out = capsys.readouterr()
    assert "jaxuvms hardware: fault: cannot write sample " in out.err
    assert "to samples.csv: No space left on device" in out.err
    assert "cannot write summary.json: No space left on device" in out.err
    assert "wrote" not in out.out  # neither file is claimed
    assert not (tmp_path / SUMMARY_NAME).exists()
    assert not (tmp_path / (SUMMARY_NAME + ".partial")).exists()
    text = (tmp_path / CSV_NAME).read_text()
    assert text.endswith("\n")  # the partial row was cut
    data = load_samples(tmp_path / CSV_NAME)
    n = len(data["k"])
    assert 3 <= n < CYCLES  # the disk filled mid-run
    np.testing.assert_array_equal(data["k"], np.arange(n))
    assert f"holds the {n} samples logged before the log failed" in out.err
    assert f"hardware loop, mode nn: log_failure after {n}/{CYCLES} cycles" in out.out
    assert f"cannot write sample {n} to" in out.err
    assert "torque off confirmed on 4/4 servos" in out.out
    assert torque_bytes(rig[0]) == [0, 0, 0, 0]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs Linux's /dev/full")
def test_log_on_a_full_device_never_arms_the_servos(tmp_path, capsys):
    """samples.csv opened onto /dev/full (every write: ENOSPC): the header cannot be written,
    so the run stops before torque is enabled; the summary (elsewhere on disk) says why."""
    (tmp_path / CSV_NAME).symlink_to("/dev/full")
    vbus, port, bus = rig = make_rig(rate_hz=RATE)
    assert run_cli_loop(tmp_path, rig) == 1
    out = capsys.readouterr()
    assert ("fault: cannot write the header to samples.csv: No space left on device"
            in out.err)
    summary = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert summary["stop_reason"] == "log_failure" and summary["cycles"] == 0
    assert summary["servos"] is None and summary["torque_off"] == {str(i): True for i in IDS}
    assert not any(pk.code in (p.Instruction.SYNC_WRITE, p.Instruction.WRITE)
                   and pk.params[0] != 24 for pk in packets(bytes(port.written)))


@pytest.mark.parametrize("make_out", [
    lambda tmp: "/proc/jaxuvms-x",  # cannot be created
    lambda tmp: (tmp / "file").touch() or str(tmp / "file"),  # an existing file
])
def test_unwritable_out_is_a_usage_error_before_the_port_is_opened(make_out, tmp_path, capsys,
                                                                   monkeypatch):
    from jaxuvms.cli import main
    from jaxuvms.hardware import bus

    def never(*args, **kwargs):
        raise AssertionError("the port was opened")

    monkeypatch.setattr(bus, "open_serial", never)
    out = make_out(tmp_path)
    assert main(["hardware", "--port", "/dev/ttyUSB0", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "jaxuvms hardware: error: --out: " in err and out in err
    assert len(err.strip().splitlines()) == 1
