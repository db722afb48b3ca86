"""How promptly the pty emulator reads, idle and under CPU load, and what a client loses.

    python benchmarks/emulator_latency.py [--packets N] [--gap-ms G] [--load K] [--client C] [--out F]

A client process writes N unanswered SYNC_WRITEs (goal position, four servos) to a
:class:`~jaxuvms.hardware.virtual.PtyServer`, G ms apart (0: back to back), and prints when it
wrote each; the server, in this process, stamps each piece it reads on arrival. The read
latency of a packet is its arrival stamp minus its write time (one CLOCK_MONOTONIC for both
processes). ``--load K`` runs K busy processes meanwhile. ``--client``: ``raw`` (pyserial
writes), ``sdk`` (dynamixel_sdk GroupSyncWrite, which clears its input before each write) or
``flush`` (pyserial ``reset_output_buffer`` -- tcflush TCOFLUSH -- before each write, as some
third-party libraries do). Prints one JSON line (and writes it, with the command and the
machine, to --out): packets parsed of N, client flushes seen,
latency median / p99 / max in ms, and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import harness

from jaxuvms.hardware.virtual import PtyServer, VirtualBus

CLIENT = """
import json, sys, time
port, n, gap, kind = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
from jaxuvms.hardware import protocol as p
packets = [p.build_sync_write(30, {i: (k % 1024).to_bytes(2, "little") for i in (1, 2, 3, 4)})
           for k in range(n)]
times = []
if kind == "sdk":
    import dynamixel_sdk as sdk
    handler = sdk.PortHandler(port)
    handler.openPort()
    ph = sdk.PacketHandler(1.0)
    for k in range(n):
        group = sdk.GroupSyncWrite(handler, ph, 30, 2)
        for i in (1, 2, 3, 4):
            group.addParam(i, list((k % 1024).to_bytes(2, "little")))
        group.txPacket()
        times.append(time.monotonic())
        time.sleep(gap)
else:
    import serial
    s = serial.Serial(port, 1_000_000, timeout=0)
    for packet in packets:
        if kind == "flush":
            s.reset_output_buffer()
        s.write(packet)
        times.append(time.monotonic())
        time.sleep(gap)
print(json.dumps(times))
"""


class StampingBus(VirtualBus):
    """Records (arrival stamp, packet) of every packet parsed (through the bus's private
    ``_dispatch``: the arrival stamp is what is measured, and only the bus sees it)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.parsed: list[tuple[float, bytes]] = []

    def _dispatch(self, raw, now):
        self.parsed.append((now, raw))
        return super()._dispatch(raw, now)


def measure(packets: int, gap_ms: float, load: int, client: str) -> dict:
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(load)]
    try:
        time.sleep(0.5 if load else 0.0)
        bus = StampingBus((1, 2, 3, 4))
        with PtyServer(bus) as server:
            run = subprocess.run([sys.executable, "-c", CLIENT, server.port_name, str(packets),
                                  str(gap_ms * 1e-3), client],
                                 capture_output=True, text=True, timeout=300, check=True)
            deadline = time.monotonic() + 5
            while len(bus.parsed) < packets and time.monotonic() < deadline:
                time.sleep(0.01)
            flushes = server.client_output_flushes
        loadavg = os.getloadavg()[0]
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    written = json.loads(run.stdout)
    arrived = {int.from_bytes(raw[8:10], "little"): t for t, raw in bus.parsed}
    latency = sorted(arrived[k % 1024] - t for k, t in enumerate(written) if k % 1024 in arrived)
    pick = lambda q: round(1e3 * latency[min(len(latency) - 1, int(q * len(latency)))], 3)  # noqa
    return {"client": client, "packets": packets, "gap_ms": gap_ms, "load_processes": load,
            "parsed": len(bus.parsed), "client_output_flushes": flushes,
            "latency_ms": ({"median": pick(0.5), "p99": pick(0.99), "max": pick(1.0)}
                           if latency else None),
            "loadavg_1min": round(loadavg, 2)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--packets", type=int, default=500)
    parser.add_argument("--gap-ms", type=float, default=2.0)
    parser.add_argument("--load", type=int, default=0)
    parser.add_argument("--client", choices=("raw", "sdk", "flush"), default="raw")
    parser.add_argument("--out", default="benchmarks/results/emulator_latency.json")
    args = parser.parse_args(argv)
    if args.packets > 1024:
        parser.error("--packets: at most 1024 (packets are told apart by their goal value)")
    res = harness.Results(args.out, __file__, argv, measurement=None)
    print(f"[machine] {harness.describe(res['machine'])}", flush=True)
    res.add("measurement", measure(args.packets, args.gap_ms, args.load, args.client))
    print(json.dumps(res["measurement"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
