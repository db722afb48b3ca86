"""``jaxuvms hardware``: the Chapter 5 compensators on four AX-12A servos, live.

``--port /dev/ttyUSB0`` runs against a real U2D2, or any port (e.g. the pty printed by
``jaxuvms emulate``: first-order virtual servos in real time). ``--emulate`` runs the same loop and bus code against four virtual
AX-12A servos backed by the simulated bench arm (starting at rest on the trajectory's first
sample), in process and on the virtual bus's clock: replies are timed by the wire, the return
delay and ``--emulate-usb-latency-ms``, the arm is simulated in 1 ms ticks, nothing sleeps in
real time, and a run is deterministic. (Simulating the arm costs about 0.3-0.6 ms of CPU per
1 ms tick here, so a real-time emulator on a pty could not keep up on a loaded machine.)

Writes ``samples.csv`` (one row per cycle, flushed every cycle) and ``summary.json`` (ISE per
joint, overruns, bus counters, torque-off confirmation) into ``--out``. Ctrl-C stops after the
current transaction and turns torque off. Exit status 0 on a completed or interrupted run, 1 on
a fault.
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

from jaxuvms.hardware.protocol import MAX_ID

MODES = ("open", "pid", "nn", "torque")  # == jaxuvms.control.bench.MODES (checked in tests)


def _positive(unit: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number > 0 {unit}, got {text!r}")
        if not value > 0 or not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be > 0 {unit}, got {text}")
        return value
    return parse


def _servo_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"servo IDs are integers in 0..{MAX_ID}, got {text!r}")
    if not 0 <= value <= MAX_ID:
        raise argparse.ArgumentTypeError(f"servo ID must be in 0..{MAX_ID} (254 is broadcast),"
                                         f" got {value}")
    return value


def _count(low: int, high: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer in {low}..{high}, got "
                                             f"{text!r}")
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be in {low}..{high}, got {value}")
        return value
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


def _emulated_bus(rate_hz: float, baudrate: int, usb_latency_s: float, timeout_s: float,
                  retries: int):
    """ServoBus on four in-process virtual AX-12A backed by the simulated arm, at rest on the
    trajectory's first sample (as the simulated bench starts); the port's virtual clock."""
    from jaxuvms.control.bench import bench_reference
    from jaxuvms.hardware.arm_plant import ArmServoPlant
    from jaxuvms.hardware.bus import ServoBus
    from jaxuvms.hardware.virtual import Timing, VirtualBus, VirtualPort

    plant = ArmServoPlant(q0=bench_reference(0, rate_hz).position)
    port = VirtualPort(VirtualBus((1, 2, 3, 4), plant=plant, baudrate=baudrate,
                                  timing=Timing(usb_latency_s=usb_latency_s)))
    return ServoBus(port, timeout_s=timeout_s, retries=retries, clock=port.clock), port


def cmd_hardware(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", args.dtype == "float64")
    from jaxuvms.hardware.bus import ServoBus, open_serial
    from jaxuvms.hardware.loop import LoopConfig, jitted_compensator, run_loop

    config = LoopConfig(mode=args.mode, rate_hz=args.rate, duration_s=args.duration,
                        servo_ids=tuple(args.ids), joint_range_rad=args.joint_range_rad,
                        max_failed_cycles=args.max_failed_cycles)
    try:
        config.validate()
    except ValueError as exc:
        print(f"jaxuvms hardware: {exc}", file=sys.stderr)
        return 2
    if args.emulate and tuple(args.ids) != (1, 2, 3, 4):
        print("jaxuvms hardware: --emulate serves servo IDs 1 2 3 4; drop --ids",
              file=sys.stderr)
        return 2
    controller = jitted_compensator(args.mode, args.rate)  # compile before touching the servos
    stop = threading.Event()
    with stop_on_signals(stop):
        if args.emulate:
            bus, port = _emulated_bus(args.rate, args.baudrate, args.emulate_usb_latency_ms * 1e-3,
                                      args.timeout_ms * 1e-3, args.retries)
            with bus:
                summary = run_loop(bus, config, Path(args.out), controller=controller,
                                   clock=port.clock, sleep=port.advance, stop=stop)
        else:
            try:
                ser = open_serial(args.port, args.baudrate)
            except OSError as exc:  # serial.SerialException is an OSError
                print(f"jaxuvms hardware: cannot open {args.port}: {exc}", file=sys.stderr)
                return 1
            try:
                with ServoBus(ser, timeout_s=args.timeout_ms * 1e-3, retries=args.retries) as bus:
                    summary = run_loop(bus, config, Path(args.out), controller=controller,
                                       stop=stop)
            except OSError as exc:
                print(f"jaxuvms hardware: the port failed during the run: {exc}; torque off "
                      f"attempted, log and summary in {args.out}", file=sys.stderr)
                return 1
    _print_summary(summary, Path(args.out))
    return 0 if summary["stop_reason"] in ("completed", "interrupted") else 1


def _print_summary(summary: dict, out: Path) -> None:
    ise = ", ".join(f"{x:.4g}" for x in summary["ise"])
    cycle = summary["cycle_s"]
    timing = (f"cycle median {1e3 * cycle['median']:.2f} ms, p99 {1e3 * cycle['p99']:.2f} ms"
              if cycle else "no cycle")
    print(f"hardware loop, mode {summary['config']['mode']}: {summary['stop_reason']} after "
          f"{summary['cycles']}/{summary['planned_cycles']} cycles; ISE per joint [{ise}] "
          f"rad^2 s; {summary['overruns']} overruns; {timing}; "
          f"retries {summary['bus_stats']['retries']}")
    if summary["fault"]:
        print(f"  fault: {summary['fault']}")
    off = summary["torque_off"]
    print(f"  torque off confirmed on {sum(off.values())}/{len(off)} servos"
          + (f" ({summary['torque_off_error']})" if summary["torque_off_error"] else ""))
    print(f"  wrote {out / 'samples.csv'} and {out / 'summary.json'}")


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
    p.add_argument("--duration", type=_positive("s"), default=20.0,
                   help="seconds (default 20, the Chapter 5 trajectory)")
    p.add_argument("--rate", type=_positive("Hz"), default=16.0,
                   help="loop rate in Hz (default 16 as in the dissertation)")
    p.add_argument("--ids", type=_servo_id, nargs=4, default=[1, 2, 3, 4],
                   metavar=("J1", "J2", "J3", "J4"), help="servo IDs of joints 1-4 (0..253)")
    p.add_argument("--out", default="runs/hardware", help="folder for samples.csv and "
                                                           "summary.json")
    p.add_argument("--joint-range-deg", type=float, nargs="+", metavar="DEG",
                   help="software joint range, LO HI for all joints or LO HI per joint "
                        "(deg, 0 = 512 counts); goals are clipped into it and the CW/CCW "
                        "angle limits; default the full -150.15..149.85 deg")
    p.add_argument("--baudrate", type=_count(7843, 1_000_000), default=1_000_000,
                   help="bus baud rate (default 1000000, the AX-12A default)")
    p.add_argument("--timeout-ms", type=_positive("ms"), default=35.0,
                   help="per-attempt status timeout (default 35 ms, safe with a 16 ms USB "
                        "latency timer; 5 ms suits a 1 ms timer)")
    p.add_argument("--retries", type=_count(0, 10), default=1,
                   help="extra attempts per READ (default 1)")
    p.add_argument("--max-failed-cycles", type=_count(0, 10_000), default=3,
                   help="consecutive cycles with a failed READ before the run stops "
                        "(default 3)")
    p.add_argument("--emulate-usb-latency-ms", type=float, default=1.0,
                   help="USB latency --emulate adds to each reply (default 1 ms)")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                   help="precision of the compensator (default float64)")
    p.set_defaults(func=_checked(p))


def _checked(parser: argparse.ArgumentParser):
    def run(args) -> int:
        args.joint_range_rad = _joint_ranges(args.joint_range_deg, parser)
        if not args.emulate_usb_latency_ms >= 0:
            parser.error(f"argument --emulate-usb-latency-ms: must be >= 0 ms, got "
                         f"{args.emulate_usb_latency_ms}")
        logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
        return cmd_hardware(args)
    return run
