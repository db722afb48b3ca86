"""``jaxuvms emulate``: four virtual AX-12A servos on a pseudo-terminal.

Prints the port path as the first line of stdout, then serves until interrupted (Ctrl-C), so
any Dynamixel tool (the SDK, Dynamixel Wizard via a pty link, ``ServoBus``) can be tried
against it: ``jaxuvms emulate`` in one shell, ``PortHandler("/dev/pts/N")`` in another.
"""

from __future__ import annotations

import argparse
import sys
import threading

from jaxuvms.hardware.cli import stop_on_signals
from jaxuvms.hardware.virtual import Faults, PtyServer, Timing, VirtualBus


def run_emulator(n_servos: int = 4, baudrate: int = 1_000_000, *, faults: Faults | None = None,
                 timing: Timing | None = None, stdout=None) -> int:
    """Serve servos with IDs 1..``n_servos`` (factory defaults, 1 Mbps) until Ctrl-C or
    SIGTERM; return 0.

    The first line written to ``stdout`` is the pty path; a summary follows. Both signals get
    their own handlers while serving (from the main thread), so they stop the server even when
    the process was started with SIGINT ignored (as a shell does for a background job).
    """
    out = stdout if stdout is not None else sys.stdout
    bus = VirtualBus(range(1, n_servos + 1), baudrate=baudrate, timing=timing, faults=faults)
    server = PtyServer(bus)
    stop = threading.Event()
    path = server.start()
    try:
        with stop_on_signals(stop):
            print(path, file=out, flush=True)
            print(f"# {n_servos} virtual AX-12A (IDs 1-{n_servos}, {baudrate} bps, factory "
                  f"defaults, Protocol 1.0); Ctrl-C stops", file=out, flush=True)
            while server.serving and not stop.wait(0.2):
                pass
    except KeyboardInterrupt:  # a second Ctrl-C
        pass
    finally:
        server.stop()
    return 0


def cmd_emulate(args) -> int:
    faults = Faults(drop=args.drop, corrupt=args.corrupt, delay=args.delay, seed=args.seed)
    timing = Timing(usb_latency_s=args.usb_latency_ms * 1e-3) if args.timing else None
    return run_emulator(args.servos, args.baudrate, faults=faults, timing=timing)


def _servo_count(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 253:
        raise argparse.ArgumentTypeError(f"must be in 1..253, got {text}")
    return value


def add_emulate_parser(subparsers) -> None:
    """Register ``emulate`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser("emulate", help="virtual AX-12A servos on a pseudo-terminal",
                              description=__doc__)
    p.add_argument("--servos", type=_servo_count, default=4, metavar="N",
                   help="number of servos, IDs 1..N (default 4)")
    p.add_argument("--baudrate", type=int, default=1_000_000,
                   help="bus baud rate the servos expect (default 1000000; a pty ignores it)")
    p.add_argument("--drop", type=float, default=0.0, help="probability a reply is dropped")
    p.add_argument("--corrupt", type=float, default=0.0,
                   help="probability a reply has one bit flipped")
    p.add_argument("--delay", type=float, default=0.0,
                   help="probability a reply is 50 ms late")
    p.add_argument("--seed", type=int, default=0, help="fault-injection seed")
    p.add_argument("--timing", action="store_true",
                   help="delay replies by wire time, return delay and USB latency")
    p.add_argument("--usb-latency-ms", type=float, default=1.0,
                   help="USB latency with --timing (default 1 ms)")
    p.set_defaults(func=cmd_emulate)

