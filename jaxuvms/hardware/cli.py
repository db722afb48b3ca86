"""``jaxuvms hardware``: the Chapter 5 compensators on four AX-12A servos, live.

``--port /dev/ttyUSB0`` runs against a real U2D2, or any port (e.g. the pty printed by
``jaxuvms emulate``: first-order virtual servos, or ``--plant arm`` the simulated arm, in real
time). ``--emulate`` runs the same loop and bus code against four virtual AX-12A servos backed
by the simulated bench arm (starting at rest on the trajectory's first sample; ``--bench FILE``
its parameters, recorded with the file's SHA-256 in ``summary.json`` as ``emulated``), in
process and on the virtual bus's clock: replies are timed by the wire, the return delay and
``--emulate-usb-latency-ms``, the arm is simulated in 1 ms ticks, one call of its jitted step
a tick, nothing sleeps in real time, and a run is deterministic.

Writes ``samples.csv`` (one row per cycle, flushed every cycle) and ``summary.json`` (ISE per
joint, overruns, bus counters, torque-off confirmation per servo) into ``--out``, which is
checked writable before the port is opened. ``--rate`` is bounded by the wire: a cycle's
100 bytes (116 in torque mode) at 10 bits a byte allow at most 1000 Hz (862 Hz) at 1 Mbps,
before any USB latency. Ctrl-C or SIGTERM stops after the current transaction and turns
torque off; both are handled from the start, while the step compiles too (a background job
started with SIGINT ignored included). Exit status 0 on a completed or interrupted run, 1 on
a fault (a servo error, lost replies, the port failing, the log failing to write), 2 on bad
usage (an option out of range, a port that cannot be opened, an unwritable ``--out``).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

from jaxuvms.argtypes import UsageError, number, writable_folder
from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware.protocol import MAX_ID, ValueRangeError

MODES = ("open", "pid", "nn", "torque")  # == jaxuvms.control.bench.MODES (checked in tests)
MAX_DURATION_S = 3600.0  # == jaxuvms.hardware.loop.MAX_DURATION_S (checked in tests)
EXCITATIONS = ("trajectory", "steps")  # == jaxuvms.hardware.loop.EXCITATIONS (checked in tests)



def baud_rate(high: int = 2_000_000):
    """An argparse ``type=``: a bit rate in 7843..``high`` bps that the AX-12A's Baud Rate
    register can be set to (``2e6 / (n + 1)``, within the UART's 3 % margin), e.g. 1000000,
    57600, 9600."""
    in_range = number(7843, high, integer=True, unit="bps")

    def parse(text: str) -> int:
        bps = in_range(text)
        try:
            ct.bps_to_baud_rate(bps)
        except ValueRangeError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return bps

    parse.__name__ = "baud rate"
    return parse

def _joint_ranges(values: list[float] | None, parser: argparse.ArgumentParser):
    """``--joint-range-deg LO HI`` (all joints) or 8 numbers (LO HI per joint) -> rad pairs."""
    from jaxuvms.hardware.loop import FULL_RANGE_RAD, N_JOINTS

    if values is None:
        return (FULL_RANGE_RAD,) * N_JOINTS
    if len(values) not in (2, 2 * N_JOINTS):
        parser.error(f"argument --joint-range-deg: give LO HI (all joints) or {2 * N_JOINTS} "
                     f"numbers (LO HI per joint), got {len(values)}")
    pairs = [tuple(values[i:i + 2]) for i in range(0, len(values), 2)]
    if len(pairs) == 1:
        pairs *= N_JOINTS
    lo_deg, hi_deg = (math.degrees(x) for x in FULL_RANGE_RAD)
    for j, (lo, hi) in enumerate(pairs, 1):
        if not lo_deg - 1e-9 <= lo < hi <= hi_deg + 1e-9:
            parser.error(f"argument --joint-range-deg: joint {j} range {lo:g} {hi:g} deg is out "
                         f"of range; allowed LO < HI within {lo_deg:.2f}..{hi_deg:.2f} deg")
    return tuple((math.radians(lo), math.radians(hi)) for lo, hi in pairs)


@contextmanager
def stop_on_signals(stop: threading.Event):
    """SIGINT/SIGTERM set ``stop`` (checked between transactions); a second SIGINT raises
    KeyboardInterrupt, which still ends with torque off."""
    def handler(signum, frame):
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def bench_from_file(path: str, dtype=None):
    """``(BenchParams, SHA-256 hex of the file)`` of the bench file ``path``
    (``jaxuvms.dynamics.bench_io``); a missing, unreadable or invalid file is a ``UsageError``
    naming ``--bench`` and the entry at fault. Compliance that no servo register holds
    exactly is served as the nearest registers' (``arm_plant.compliance_registers``), and
    said so on stderr."""
    import hashlib

    from jaxuvms.dynamics.bench_io import load_bench
    from jaxuvms.hardware.arm_plant import compliance_rounding

    try:
        params = load_bench(path, dtype=dtype)
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except (OSError, ValueError) as exc:  # FileNotFoundError, ModelFileError, bad UTF-8
        raise UsageError(f"--bench {path}: {exc}") from None
    for line in compliance_rounding(params):
        print(f"note: --bench {path}: {line} (the nearest values the servo registers hold)",
              file=sys.stderr)
    return params, digest


def _emulated_bus(rate_hz: float, baudrate: int, usb_latency_s: float, timeout_s: float,
                  retries: int, params=None):
    """``arm_plant.emulated_arm_bus`` (``params``, default the seed bench) at rest on the
    trajectory's first sample (as the simulated bench starts)."""
    from jaxuvms.control.bench import bench_reference
    from jaxuvms.hardware.arm_plant import emulated_arm_bus

    return emulated_arm_bus(params, bench_reference(0, rate_hz).position, baudrate=baudrate,
                            usb_latency_s=usb_latency_s, timeout_s=timeout_s, retries=retries)


def cmd_hardware(args, stop: threading.Event) -> int:
    """Run ``hardware`` with ``stop`` already wired to SIGINT/SIGTERM (:func:`_checked`)."""
    out = writable_folder(args.out)
    import jax

    jax.config.update("jax_enable_x64", args.dtype == "float64")
    from jaxuvms.hardware.bus import ServoBus, open_serial
    from jaxuvms.hardware.loop import LoopConfig, jitted_compensator

    config = LoopConfig(mode=args.mode, rate_hz=args.rate, duration_s=args.duration,
                        servo_ids=tuple(args.ids), joint_range_rad=args.joint_range_rad,
                        max_failed_cycles=args.max_failed_cycles, excitation=args.excitation)
    try:
        config.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.emulate and tuple(args.ids) != (1, 2, 3, 4):
        raise UsageError("--emulate serves servo IDs 1 2 3 4; drop --ids")
    if args.bench is not None and not args.emulate:
        raise UsageError("--bench needs --emulate (it sets the simulated arm's parameters)")
    plant_record = None
    if args.emulate:
        params, digest = (bench_from_file(args.bench) if args.bench is not None
                          else (None, None))
        bus, port = _emulated_bus(args.rate, args.baudrate, args.emulate_usb_latency_ms * 1e-3,
                                  args.timeout_ms * 1e-3, args.retries, params)
        schedule = {"clock": port.clock, "sleep": port.advance}
        plant_record = _plant_record(port.bus.plant, args.bench, digest)
    else:
        try:
            ser = open_serial(args.port, args.baudrate)
        except OSError as exc:  # serial.SerialException is an OSError
            raise UsageError(f"--port: cannot open {args.port}: {exc}") from None
        bus, schedule = ServoBus(ser, timeout_s=args.timeout_ms * 1e-3, retries=args.retries), {}
    with bus:
        print(f"hardware loop, mode {args.mode}: compiling the compensator step (Ctrl-C "
              f"stops)", flush=True)
        try:
            controller = jitted_compensator(args.mode, args.rate)  # before touching the servos
        except KeyboardInterrupt:  # a second Ctrl-C while compiling
            print("hardware loop: interrupted while compiling; no servo was touched")
            return 0
        return run_and_report(bus, config, out, controller=controller, stop=stop,
                              record=plant_record, **schedule)


def _plant_record(plant, bench: str | None, digest: str | None) -> dict:
    """What simulated the servos of an ``--emulate`` run, for its ``summary.json``: the bench
    file (path, SHA-256; None for the seed bench), the parameters in SI units, the compliance
    registers the servos powered on with, the start."""
    import numpy as np

    from jaxuvms.dynamics.bench_arm import FIELD_SHAPES
    from jaxuvms.hardware.arm_plant import compliance_registers

    return {"plant": "simulated Chapter 5 arm (jaxuvms.hardware.arm_plant.ArmServoPlant)",
            "bench_file": bench, "bench_sha256": digest,
            "bench_params": {name: np.asarray(getattr(plant.params, name)).tolist()
                             for name in FIELD_SHAPES},
            "compliance_registers": compliance_registers(plant.params),
            "start_rad": np.asarray(plant.state.q).tolist()}


def run_and_report(bus, config, out: Path, *, record: dict | None = None, **run) -> int:
    """:func:`~jaxuvms.hardware.loop.run_loop` on ``bus``, its outcome printed; the exit
    status: 0 for a completed or interrupted run, 1 for a fault. ``record`` (e.g. what
    simulated the servos) is written into ``summary.json`` as ``emulated``."""
    from jaxuvms.hardware.loop import run_loop

    summary = run_loop(bus, config, out, extra=None if record is None else {"emulated": record},
                       **run)
    _print_summary(summary, Path(out))
    return 0 if summary["stop_reason"] in ("completed", "interrupted") else 1


def _print_summary(summary: dict, out: Path) -> None:
    """What the run did, and only what is true: the fault, torque off per servo, which files
    were written (stderr for the fault and what was not confirmed or not written)."""
    ise = ", ".join(f"{x:.4g}" for x in summary["ise"])
    cycle = summary["cycle_s"]
    timing = (f"cycle median {1e3 * cycle['median']:.2f} ms, p99 {1e3 * cycle['p99']:.2f} ms"
              if cycle else "no cycle")
    print(f"hardware loop, mode {summary['config']['mode']}: {summary['stop_reason']} after "
          f"{summary['cycles']}/{summary['planned_cycles']} cycles; ISE per joint [{ise}] "
          f"rad^2 s; {summary['overruns']} overruns; {timing}; "
          f"retries {summary['bus_stats']['retries']}")
    if summary["fault"]:
        print(f"jaxuvms hardware: fault: {summary['fault']}", file=sys.stderr)
    off = summary["torque_off"]
    print(f"  torque off confirmed on {sum(off.values())}/{len(off)} servos")
    for servo_id, detail in summary["torque_off_detail"].items():
        print(f"  servo {servo_id}: {detail}", file=sys.stdout if off[servo_id] else sys.stderr)
    csv_path = out / "samples.csv"
    if not csv_path.exists():
        print(f"jaxuvms hardware: no {csv_path} was written", file=sys.stderr)
    elif summary["stop_reason"] == "log_failure" or summary["log_error"]:
        problem = f" ({summary['log_error']})" if summary["log_error"] else ""
        print(f"jaxuvms hardware: {csv_path} holds the {summary['cycles']} samples logged "
              f"before the log failed{problem}", file=sys.stderr)
    else:
        print(f"  wrote {csv_path} ({summary['cycles']} samples)")
    if summary["summary_error"]:
        print(f"jaxuvms hardware: {summary['summary_error']}; the summary is only what is "
              f"printed here", file=sys.stderr)
    else:
        print(f"  wrote {out / 'summary.json'}")


def add_hardware_parser(subparsers) -> None:
    """Register ``hardware`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser("hardware", help="the Chapter 5 servo loop on AX-12A servos",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial port of the U2D2, e.g. /dev/ttyUSB0")
    where.add_argument("--emulate", action="store_true",
                       help="run against in-process virtual servos backed by the simulated "
                            "arm, on the virtual bus's clock (deterministic, no real sleeping)")
    p.add_argument("--mode", choices=MODES, default="nn",
                   help="compensator: open loop, PID on the input, neural network (5.8-5.15),"
                        " torque law (5.4-5.7); default nn")
    p.add_argument("--duration", type=number(0, MAX_DURATION_S, low_open=True, unit="s"),
                   default=20.0, help="seconds, at most one hour (default 20, the Chapter 5 "
                                      "trajectory)")
    p.add_argument("--excitation", choices=EXCITATIONS, default="trajectory",
                   help="the reference: the Chapter 5 trajectory (default), or steps of the "
                        "goal for identification (`jaxuvms identify bench`: levels within 30 "
                        "deg of the trajectory's start, each held 0.5 s, the same every run)")
    p.add_argument("--rate", type=number(0, low_open=True, unit="Hz"), default=16.0,
                   help="loop rate in Hz (default 16 as in the dissertation), at most what "
                        "the wire carries: baud rate / (10 bits x 100 bytes a cycle, 116 in "
                        "torque mode), 1000 Hz at 1 Mbps; USB latency lowers what holds")
    p.add_argument("--ids", type=number(0, MAX_ID, integer=True), nargs=4, default=[1, 2, 3, 4],
                   metavar=("J1", "J2", "J3", "J4"), help="servo IDs of joints 1-4 (0..253)")
    p.add_argument("--out", default="runs/hardware", help="folder for samples.csv and "
                                                           "summary.json")
    p.add_argument("--joint-range-deg", type=number(unit="deg"), nargs="+", metavar="DEG",
                   help="software joint range, LO HI for all joints or LO HI per joint "
                        "(deg, 0 = 512 counts); goals are clipped into it and the CW/CCW "
                        "angle limits; default the full -150.15..149.85 deg")
    p.add_argument("--baudrate", type=baud_rate(1_000_000),
                   default=1_000_000,
                   help="bus baud rate (default 1000000, the AX-12A default)")
    p.add_argument("--timeout-ms", type=number(0, 1000, low_open=True, unit="ms"), default=35.0,
                   help="per-attempt status timeout (default 35 ms, safe with a 16 ms USB "
                        "latency timer; 5 ms suits a 1 ms timer)")
    p.add_argument("--retries", type=number(0, 10, integer=True), default=1,
                   help="extra attempts per READ (default 1)")
    p.add_argument("--max-failed-cycles", type=number(0, 10_000, integer=True), default=3,
                   help="consecutive cycles with a failed READ before the run stops "
                        "(default 3)")
    p.add_argument("--bench", metavar="FILE",
                   help="with --emulate: the simulated arm's parameters from a bench file "
                        "(TOML, jaxuvms.dynamics.bench_io; default the seed bench); its path, "
                        "SHA-256 and parameters go into summary.json (\"emulated\")")
    p.add_argument("--emulate-usb-latency-ms", type=number(0, 1000, unit="ms"), default=1.0,
                   help="USB latency --emulate adds to each reply (default 1 ms)")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                   help="precision of the compensator (default float64)")
    p.set_defaults(func=_checked(p))


def _checked(parser: argparse.ArgumentParser):
    def run(args) -> int:
        stop = threading.Event()
        with stop_on_signals(stop):  # first: Ctrl-C and SIGTERM work while JAX loads and
            args.joint_range_rad = _joint_ranges(args.joint_range_deg, parser)  # compiles
            _check_rate(args, parser)
            logging.basicConfig(level=logging.WARNING,
                                format="%(levelname)s %(name)s: %(message)s")
            return cmd_hardware(args, stop)
    return run


def _check_rate(args, parser: argparse.ArgumentParser) -> None:
    """``--rate`` at most :func:`~jaxuvms.hardware.loop.max_rate_hz` at ``--baudrate``: a
    cycle's bytes must fit on the wire in one period."""
    from jaxuvms.hardware.loop import cycle_bytes, max_rate_hz

    limit = max_rate_hz(args.baudrate, args.mode)
    if args.rate > limit:
        parser.error(f"argument --rate: must be <= {limit:.4g} Hz at --baudrate "
                     f"{args.baudrate} in mode {args.mode}, got {args.rate:g}: a cycle puts "
                     f"{cycle_bytes(args.mode)} bytes on the wire (4 READs, their statuses, "
                     f"one SYNC_WRITE) at 10 bits a byte, before any USB latency")
