"""The cluster options of ``jaxuvms sweep`` and ``jaxuvms tune`` (``jaxuvms.studies.cluster``
describes them): parsed and checked for options that do not go together, before anything
joins."""

from __future__ import annotations

import argparse

from jaxuvms.argtypes import UsageError, number
from jaxuvms.studies.cluster import (
    DEFAULT_BARRIER_TIMEOUT,
    DEFAULT_HEARTBEAT_TIMEOUT,
    MAX_PROCESSES,
    MAX_TIMEOUT,
)


def host_port(text: str) -> str:
    """An argparse ``type=``: ``HOST:PORT`` (``[IPv6]:PORT`` too), PORT an integer in
    [1, 65535]; returned unchanged."""
    host, sep, port = text.rpartition(":")
    bare = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not bare or any(c.isspace() or c in "[]" for c in bare):
        raise argparse.ArgumentTypeError(f"must be HOST:PORT (e.g. 10.0.0.1:1234), got {text!r}")
    if not (port.isdigit() and 1 <= int(port) <= 65535):
        raise argparse.ArgumentTypeError(f"must be HOST:PORT with PORT an integer in [1, 65535], "
                                         f"got {text!r}")
    return text


def add_cluster_options(parser: argparse.ArgumentParser):
    """The cluster options (see the module docstring) as one argument group of ``parser``."""
    g = parser.add_argument_group("cluster (jax.distributed; docs/cluster.md)")
    g.add_argument("--cluster", choices=("auto",), default=None,
                   help="join the cluster jax.distributed.initialize() detects (Slurm, Open MPI, "
                        "JAX_COORDINATOR_ADDRESS)")
    g.add_argument("--coordinator", type=host_port, default=None, metavar="HOST:PORT",
                   help="address of process 0's coordinator, the same on every process")
    g.add_argument("--num-processes", type=number(1, MAX_PROCESSES, integer=True), default=None,
                   metavar="N", help=f"processes in the cluster, at most {MAX_PROCESSES}")
    g.add_argument("--process-id", type=number(0, MAX_PROCESSES - 1, integer=True), default=None,
                   metavar="I", help="this process's index, in [0, N - 1]")
    g.add_argument("--heartbeat-timeout", type=number(1, MAX_TIMEOUT, integer=True, unit="s"),
                   default=DEFAULT_HEARTBEAT_TIMEOUT, metavar="S",
                   help="a process silent this long is dead, and JAX ends the others "
                        "(default %(default)s)")
    g.add_argument("--barrier-timeout", type=number(0, MAX_TIMEOUT, low_open=True, unit="s"),
                   default=DEFAULT_BARRIER_TIMEOUT, metavar="S",
                   help="how long a process waits for the others at a barrier: one that "
                        "finished its work, and (tune) one that compiled a program on the "
                        "sharded ensemble or is about to call it (default %(default)s)")


def cluster_request(args) -> dict | None:
    """The ``jax.distributed.initialize`` arguments the options ask for, or None (no cluster);
    a UsageError names the options that do not go together."""
    explicit = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
                "--process-id": args.process_id}
    given = [k for k, v in explicit.items() if v is not None]
    if args.cluster == "auto":
        if given:
            raise UsageError(f"--cluster auto: detects {', '.join(explicit)} itself; do not "
                             f"also give {', '.join(given)}")
        request = {}
    elif not given:
        return None
    elif len(given) < len(explicit):
        missing = [k for k in explicit if k not in given]
        raise UsageError(f"{', '.join(given)}: also needs {', '.join(missing)} (all three, or "
                         "--cluster auto)")
    elif args.process_id >= args.num_processes:
        raise UsageError(f"--process-id: must be in [0, {args.num_processes - 1}] (--num-processes "
                         f"{args.num_processes}), got {args.process_id}")
    else:
        request = {"coordinator_address": args.coordinator,
                   "num_processes": args.num_processes, "process_id": args.process_id}
    timeout = args.heartbeat_timeout
    return {**request, "heartbeat_timeout_seconds": timeout, "shutdown_timeout_seconds": timeout}
