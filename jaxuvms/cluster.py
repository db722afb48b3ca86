"""Joining a ``jax.distributed`` cluster from the command line (issue 19).

``jaxuvms sweep`` runs on several processes (hosts, or GPUs of one host) when it is given

- ``--coordinator HOST:PORT --num-processes N --process-id I`` (all three, the same
  ``HOST:PORT`` and ``N`` on every process, ``I`` in ``[0, N - 1]`` and different on each), or
- ``--cluster auto``: ``jax.distributed.initialize()`` finds them itself, from Slurm
  (``srun``: ``SLURM_JOB_ID``, ``SLURM_STEP_NODELIST``, ``SLURM_NTASKS``, ``SLURM_PROCID``,
  ``SLURM_LOCALID``; the coordinator is the step's first node), Open MPI (``mpirun``:
  ``OMPI_MCA_orte_hnp_uri`` and ``OMPI_COMM_WORLD_*``) or ``JAX_COORDINATOR_ADDRESS`` with the
  others. Under Slurm and Open MPI JAX then gives each process only the GPU of its local rank
  (one task per GPU); set ``JAX_LOCAL_DEVICE_IDS`` to give a process several.

The process joins before it computes anything (``jax.distributed.initialize`` must come before
the first JAX computation) and leaves with ``jax.distributed.shutdown()`` when its command ends
normally. Two timeouts bound a cluster whose processes do not all finish:

- ``--heartbeat-timeout S`` (JAX's heartbeat, default 100 s as in JAX): a process killed or lost
  is declared dead by the coordinator after S seconds without heartbeats, and JAX then ends
  every other process (SIGABRT, exit status 134, "Terminating process because the JAX
  distributed service detected fatal errors"). A process that fails with an error leaves the
  same way: its exit waits S seconds at JAX's shutdown barrier, then all processes end.
- ``--barrier-timeout S`` (default one day): how long a process that finished its own work
  waits at a barrier (:func:`barrier`) for the others, which may simply be slower.

The barrier is the coordination service's own (``wait_at_barrier`` of JAX's distributed
client, as JAX's multi-process test harness uses it), not
``multihost_utils.sync_global_devices``: the latter is a collective whose CPU implementation
(Gloo) fails after 30 s when one process reaches it later than another (measured here), which a
sweep whose processes have unequal work cannot promise.
"""

from __future__ import annotations

import argparse

from jaxuvms.argtypes import UsageError, number

MAX_PROCESSES = 1 << 16
DEFAULT_HEARTBEAT_TIMEOUT = 100  # s, jax.distributed.initialize's default
MAX_TIMEOUT = 30 * 86400  # s
DEFAULT_BARRIER_TIMEOUT = 86400  # s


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
                   help="how long a process that finished waits for the others (default "
                        "%(default)s)")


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


def join(request: dict):
    """``jax.distributed.initialize(**request)``; a ``--cluster auto`` that finds no cluster
    is a UsageError."""
    import jax

    try:
        jax.distributed.initialize(**request)
    except ValueError as exc:  # JAX: "coordinator_address should be defined." and the like
        if "coordinator_address" in request:  # explicit options, checked by cluster_request
            raise
        raise UsageError(f"--cluster auto: no Slurm, Open MPI or JAX_COORDINATOR_ADDRESS "
                         f"environment found ({exc}); give --coordinator, --num-processes and "
                         "--process-id instead") from None


def leave():
    """``jax.distributed.shutdown()``: JAX's shutdown barrier, so every process calls it."""
    import jax

    jax.distributed.shutdown()


def barrier(name: str, timeout_s: float):
    """Wait until every process of the cluster reaches the barrier ``name``, at most
    ``timeout_s`` seconds (then JAX raises ``JaxRuntimeError`` ``DEADLINE_EXCEEDED``, naming
    the processes that did not arrive)."""
    from jax._src import distributed  # the client; JAX exposes no public timed barrier

    client = distributed.global_state.client
    if client is None:
        raise RuntimeError("barrier: this process has not joined a jax.distributed cluster")
    client.wait_at_barrier(name, int(timeout_s * 1000))
