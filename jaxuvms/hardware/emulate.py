"""``jaxuvms emulate``: four virtual AX-12A servos on a pseudo-terminal.

Prints the port path as the first line of stdout, then serves until interrupted (Ctrl-C), so
any Dynamixel tool (the SDK, Dynamixel Wizard via a pty link, ``ServoBus``) can be tried
against it: ``jaxuvms emulate`` in one shell, ``PortHandler("/dev/pts/N")`` in another. Every
option is checked before any work (exit status 2 and one line naming the option and its range).

``--plant first-order`` (the default): each servo slews to its goal with no load or inertia
(``virtual.FirstOrderServoPlant``; Present Load is the drive output). ``--plant arm``: four
servos (IDs 1-4) are joints 1-4 of the simulated Chapter 5 arm (``arm_plant``: gravity,
inertia, friction, the AX-12A servo model with the compliance registers), at rest at
``--start-deg`` (default 0 0 0 0, upright), its parameters from ``--bench FILE``
(``dynamics.bench_io``; default the seed bench), in float64; Present Position, Speed and Load
are what the model gives (a joint held against gravity reads its load, a joint carries loads
under the punch by switching, a sag creeps under friction). The arm's tick is compiled once,
before the port is printed, and the ticks between packets run as one call
(``BlockArmServoPlant.advance_ticks``). The closing summary says whether the plant kept real
time (ticks computed, real-time factor, worst tick lateness, ticks more than 20 ms late); the
first late tick also prints a warning on stderr.

Serving (:class:`~jaxuvms.hardware.virtual.PtyServer`): one thread blocks in ``select`` on the
pty and stamps what it reads on arrival; another parses it at those times, steps the servos
(the first-order ones in plain Python; the arm in one jitted call) and answers. Nothing ticks
while first-order servos are at rest (the arm, never at rest in this sense, is stepped every
10 ms). For the first-order servos, measured on an AMD EPYC (Zen 3, AVX2), 2 cores, background load average 11-14 (other jobs), 2026-12-17,
with ``python benchmarks/emulator_latency.py`` and the options named below:

* idle CPU (``/proc/<pid>/stat`` utime + stime over 10 s, 5 s after start): 13.8 % of a core
  before (it woke every 10 ms to compute 10 servo ticks), 0 clock ticks (< 0.1 %) now;
* read latency (``python benchmarks/emulator_latency.py``: arrival stamp minus the client's
  time after its ``write``; 500 SYNC_WRITEs 2 ms apart): median 0.02 ms, p99 0.5 ms, max
  2.3 ms; with ``--load 2`` (two busy processes) p99 18 ms, max 28 ms (before: max 3.4 ms and
  1.5 s, the reads waiting behind the parsing);
* 1000 back to back (``--gap-ms 0 --packets 1000``): all parsed, max 11 ms, with ``--load 2``
  max 57 ms; the SDK (``--client sdk``) with ``--load 2``: all 1000, max 71 ms. Before, 3, 552
  and 360 of them were lost: the 100 ms inter-byte rule was applied at read time, so a packet
  split across two reads with a slow parse between them was taken for a cut one.

The arm (``python benchmarks/emulator_realtime.py``, same machine, load average 9-15 from
other jobs, two runs on 2026-12-17, the second in ``benchmarks/results/emulator_realtime.json``;
first / second): a tick costs 207 / 357 us one call a tick (``ArmServoPlant``), 31 / 62 us in
a call of 10 ticks (what the served bus does every 10 ms between packets), 8.9 / 18 us in a
call of 100 (medians of 7 interleaved rounds; the best round 197-205, 26-31 and 8.4-9.0 us in
both). Served to ``jaxuvms hardware --port <pty> --mode nn --duration 20``: real-time factor
4.9 / 5.3, the loop completed 320 of 320 cycles (9 / 0 overruns, 5 / 0 retries); yet 2133 of
29028 / 1682 of 31695 ticks (7 / 5 %) came more than 20 ms after they were due, worst 154 /
53 ms, and the emulator warned: at that load the process waits for a core. One call a tick
served the same way: real-time factor 0.97 / 1.00, worst lateness 7.1 / 5.0 s, all but 9 / 5
ticks late, and the loop stopped at start-up (its reads timed out). Compiling the tick:
19.5 / 16.7 s (start-up with the compilation cache warm: 7.4 s in the first run).
With the implicit Coulomb friction step (``bench_arm.stick_slip_velocity``), 2026-12-18,
``python benchmarks/emulator_realtime.py --no-before --rounds 5`` at load average 3: a tick
costs 269 us one call a tick, 50 us in a call of 10, 21 us in a call of 100 (medians; best
258, 43, 20); served to the same 20 s nn loop: real-time factor 5.5, 320 of 320 cycles,
13 of 24384 ticks more than 20 ms late (worst 23 ms), compiling the tick 5.4 s. A run at load
13-14 (other jobs) fell behind: 8471 of 23747 ticks late (worst 277 ms), and the loop stopped
after 200 of 320 cycles on read timeouts.

What remains: (1) a client that flushes its output before each write (pyserial
``reset_output_buffer``, ``tcflush(TCOFLUSH)``; ``--client flush``) loses packets the kernel
has not yet passed from the pty's buffer to its reader, however promptly the emulator reads
(the kernel hands bytes over from a worker thread): of 500 written 2 ms apart, 0 to 194 were
lost in runs of the old server, this one and this one without packet mode alike, varying with
the machine's background load; of 500 back to back, 102 (old) and 63 (now). The emulator counts such flushes (packet mode) and
warns when it stops; use a client that does not flush output, or keep writes that need no
answer followed by a read. (2) Under load a reply can wait for the GIL and the scheduler:
the tens of ms above, close to the SDK's own 34 ms read timeout.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading

from jaxuvms.argtypes import UsageError, number
from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware.cli import bench_from_file, baud_rate, stop_on_signals
from jaxuvms.hardware.protocol import MAX_ID
from jaxuvms.hardware.virtual import Faults, PtyServer, ServoPlant, Timing, VirtualBus

PLANTS = ("first-order", "arm")
ARM_SERVOS = 4  # == bench_arm.N_JOINTS (checked in tests)
LATE_S = 0.02  # a tick computed more than this after it was due is late
# The servo's range, 0..1023 counts = 0..300 deg, in deg from 512 counts.
START_DEG_RANGE = tuple(math.degrees(ct.position_to_rad(c)) for c in (0, ct.POSITION_MAX))


def run_emulator(n_servos: int = 4, baudrate: int = 1_000_000, *, faults: Faults | None = None,
                 timing: Timing | None = None, plant: ServoPlant | None = None,
                 plant_name: str = "factory defaults", stdout=None) -> int:
    """Serve servos with IDs 1..``n_servos`` (factory defaults but Baud Rate, which is set to
    ``baudrate``) on ``plant`` (default :class:`~jaxuvms.hardware.virtual.FirstOrderServoPlant`,
    servos in ID order; ``plant_name`` says what it is in the banner) until Ctrl-C or SIGTERM;
    return 0, or 1 if the pty failed.

    The first line written to ``stdout`` is the pty path; a summary follows (bytes served,
    how often the client flushed its unsent output, which can lose writes: see the module
    docstring; and whether the plant kept real time: ticks computed, their real-time factor,
    the worst tick lateness and the ticks later than ``LATE_S``). The first late tick also
    prints a warning on stderr while serving (once). Both signals get their own handlers
    while serving (from the main thread), so they stop the server even when the process was
    started with SIGINT ignored (as a shell does for a background job).
    """
    out = stdout if stdout is not None else sys.stdout
    bus = VirtualBus(range(1, n_servos + 1), plant=plant, baudrate=baudrate, timing=timing,
                     faults=faults)
    for servo in bus.servos:
        servo.set("baud_rate", ct.bps_to_baud_rate(baudrate))
    server = PtyServer(bus, late_s=LATE_S)
    stop = threading.Event()
    path = server.start()
    warned = False
    try:
        with stop_on_signals(stop):
            print(path, file=out, flush=True)
            print(f"# {n_servos} virtual AX-12A (IDs 1-{n_servos}, {baudrate} bps, "
                  f"{plant_name}, Protocol 1.0); Ctrl-C stops", file=out, flush=True)
            while server.serving and not stop.wait(0.2):
                warned = warned or _warn_if_behind(server)
    except KeyboardInterrupt:  # a second Ctrl-C
        pass
    finally:
        server.stop()
    if not warned:
        _warn_if_behind(server)
    print(f"# read {server.bytes_read} bytes; the client flushed its unsent output "
          f"{server.client_output_flushes} times", file=out, flush=True)
    print(f"# {real_time_summary(server)}", file=out, flush=True)
    if server.client_output_flushes:
        print("jaxuvms emulate: warning: the client discarded its unsent output (tcflush "
              "TCOFLUSH) before writes; on a pty that loses any packet not yet passed on, "
              "e.g. an unanswered SYNC_WRITE", file=sys.stderr)
    if server.error is not None:
        print(f"jaxuvms emulate: the pty failed: {server.error}", file=sys.stderr)
        return 1
    return 0


def real_time_summary(server: PtyServer) -> str:
    """One line: ticks computed (not counting ticks at rest), real-time factor, worst
    lateness, late ticks."""
    late = server.lateness
    factor = late.real_time_factor
    if factor is None:
        return "real time: no tick computed (the servos stayed at rest)"
    verdict = "kept real time" if late.late_ticks == 0 else "fell behind real time"
    return (f"real time: {late.ticks} ticks ({late.ticks * 1e-3:.3f} s simulated) computed in "
            f"{late.compute_s:.3f} s (real-time factor {factor:.3g}); worst tick lateness "
            f"{1e3 * late.worst_s:.1f} ms; {late.late_ticks} ticks later than "
            f"{1e3 * late.late_s:g} ms: {verdict}")


def _warn_if_behind(server: PtyServer) -> bool:
    """Print the falling-behind warning if a tick was late; whether it was."""
    late = server.lateness
    if not late.late_ticks:
        return False
    print(f"jaxuvms emulate: warning: the plant fell behind real time: {late.late_ticks} "
          f"ticks computed more than {1e3 * late.late_s:g} ms after they were due (worst "
          f"{1e3 * late.worst_s:.1f} ms); replies show the servos that late; the summary "
          f"counts them", file=sys.stderr, flush=True)
    return True


def cmd_emulate(args) -> int:
    faults = Faults(drop=args.drop, corrupt=args.corrupt, delay=args.delay, seed=args.seed)
    timing = Timing(usb_latency_s=args.usb_latency_ms * 1e-3) if args.timing else None
    if args.plant == "first-order":
        for option, value in (("--start-deg", args.start_deg), ("--bench", args.bench)):
            if value is not None:
                raise UsageError(f"{option} needs --plant arm (the first-order servos start at "
                                 f"512 counts and have no arm)")
        return run_emulator(args.servos, args.baudrate, faults=faults, timing=timing)
    if args.servos != ARM_SERVOS:
        raise UsageError(f"--plant arm serves exactly {ARM_SERVOS} servos (joints 1-4, IDs "
                         f"1-4); --servos must be {ARM_SERVOS} or left out, got {args.servos}")
    plant, name = _arm_plant(args.start_deg or [0.0] * ARM_SERVOS, args.bench)
    return run_emulator(ARM_SERVOS, args.baudrate, faults=faults, timing=timing, plant=plant,
                        plant_name=name)


def _arm_plant(start_deg, bench: str | None):
    """The simulated arm at rest at ``start_deg`` (float64), its parameters from ``bench``
    (default the seed's); ``(plant, banner text)``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxuvms.hardware.arm_plant import BlockArmServoPlant

    params, digest = bench_from_file(bench, "float64") if bench else (None, None)
    print("# compiling the arm's tick, once, before serving", file=sys.stderr, flush=True)
    plant = BlockArmServoPlant(params, [math.radians(a) for a in start_deg], dtype="float64")
    source = f"bench file {bench}, SHA-256 {digest[:12]}" if bench else "seed bench"
    start = " ".join(f"{a:g}" for a in start_deg)
    return plant, f"the simulated Chapter 5 arm ({source}), at rest at {start} deg"


def _start_angle(text: str) -> float:
    """An argparse ``type=``: a joint angle in deg within the servo's range."""
    lo, hi = START_DEG_RANGE
    allowed = f"in {lo:.2f}..{hi:.2f} deg (the servo's 0..300 deg, 0 = 512 counts)"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number {allowed}, got {text!r}") from None
    if not lo - 1e-9 <= value <= hi + 1e-9:  # nan fails too
        raise argparse.ArgumentTypeError(f"must be {allowed}, got {value:g}")
    return value


MAX_USB_LATENCY_MS = 1000.0  # an FTDI latency timer is 1-255 ms; more is no real adapter


def add_emulate_parser(subparsers) -> None:
    """Register ``emulate`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser("emulate", help="virtual AX-12A servos on a pseudo-terminal",
                              description=__doc__[:__doc__.index("\n\nServing")])
    probability = number(0, 1)
    p.add_argument("--plant", choices=PLANTS, default="first-order",
                   help="what moves the servos: first-order (default: each slews to its goal, "
                        "no load or inertia, Present Load = the drive output) or arm (the "
                        "simulated Chapter 5 arm, joints 1-4 = IDs 1-4: gravity, inertia, "
                        "friction, the AX-12A servo model; exactly 4 servos)")
    p.add_argument("--servos", type=number(1, MAX_ID, integer=True), default=4, metavar="N",
                   help=f"number of servos, IDs 1..N, N in 1..{MAX_ID} (default 4; "
                        f"--plant arm: 4)")
    p.add_argument("--start-deg", type=_start_angle, nargs=ARM_SERVOS, metavar="DEG",
                   help="--plant arm: the joint angles the arm starts at rest at, 4 numbers "
                        "in deg, each in -150.15..149.85 (0 = 512 counts; default 0 0 0 0, "
                        "upright)")
    p.add_argument("--bench", metavar="FILE",
                   help="--plant arm: the arm's parameters from a bench file (TOML, "
                        "jaxuvms.dynamics.bench_io; default the seed bench)")
    p.add_argument("--baudrate", type=baud_rate(), default=1_000_000,
                   help="bus baud rate the servos are set to: 7843..2000000 bps within 3 %% "
                        "of 2000000 / (n + 1) (default 1000000; a pty ignores it, --timing "
                        "uses it for wire time)")
    p.add_argument("--drop", type=probability, default=0.0,
                   help="probability in [0, 1] a reply is dropped (default 0)")
    p.add_argument("--corrupt", type=probability, default=0.0,
                   help="probability in [0, 1] a reply has one bit flipped (default 0)")
    p.add_argument("--delay", type=probability, default=0.0,
                   help="probability in [0, 1] a reply is 50 ms late (default 0)")
    p.add_argument("--seed", type=number(0, integer=True), default=0,
                   help="fault-injection seed, an integer >= 0 (default 0)")
    p.add_argument("--timing", action="store_true",
                   help="delay replies by wire time, return delay and USB latency")
    p.add_argument("--usb-latency-ms", type=number(0, MAX_USB_LATENCY_MS, unit="ms"),
                   default=1.0, help=f"USB latency with --timing, 0..{MAX_USB_LATENCY_MS:g} ms "
                                     f"(default 1 ms)")
    p.set_defaults(func=cmd_emulate)

