"""Joining a ``jax.distributed`` cluster from the command line (issue 19); its options are
parsed by ``jaxuvms.cli.cluster``.

``jaxuvms sweep`` and ``jaxuvms tune`` run on several processes (hosts, or GPUs of one host)
when they are given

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

import hashlib
import itertools
import time

from jaxuvms.argtypes import UsageError

MAX_PROCESSES = 1 << 16
DEFAULT_HEARTBEAT_TIMEOUT = 100  # s, jax.distributed.initialize's default
MAX_TIMEOUT = 30 * 86400  # s
DEFAULT_BARRIER_TIMEOUT = 86400  # s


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
    _client("barrier").wait_at_barrier(name, int(timeout_s * 1000))


def _client(what: str):
    from jax._src import distributed  # the client; JAX exposes no public timed barrier

    client = distributed.global_state.client
    if client is None:
        raise RuntimeError(f"{what}: this process has not joined a jax.distributed cluster")
    return client


_MEETINGS = itertools.count()  # the programs' barrier ids: every process meets in one order


class Program:
    """``jax.jit(fn)`` compiled ahead (``lower(*args).compile()``) once, by ``compile`` or the
    first call, for those arguments' shapes; the compiled object is what every call runs (a
    call with other shapes is refused by JAX, not compiled again).

    On a cluster (``barrier_timeout`` in s, not None) a program that holds a collective must
    be entered by every process within Gloo's 30 s of the others: the first call on CPU opens
    a Gloo context whose key-value wait has that fixed limit, which no JAX or XLA option
    raises (XLA's ``--xla_cpu_collective_timeout_seconds`` bounds the collectives once open,
    not the context), and one process may still be compiling for minutes when another
    arrives (seen: ``docs/cluster.md``, "Tuning on a cluster"). So the first call, after the
    compilation, puts the SHA-256 of the lowered program in the coordination service's
    key-value store, meets the others at a ``barrier`` (no 30 s limit: ``barrier_timeout``)
    and refuses a program that differs from another process's (the processes must run one
    program); and every call meets the others at a barrier first, since between two calls a
    process may do work of its own of uneven length (an evaluation that only it runs,
    process 0's files). One process (``barrier_timeout`` None): no barrier, no key, as a
    plain ``jax.jit``."""

    def __init__(self, fn, name: str, barrier_timeout=None):
        self.fn, self.name, self.barrier_timeout = fn, name, barrier_timeout
        self.compiled, self.compile_s, self.digest = None, None, None

    def compile(self, *args) -> float:
        """Compile for ``args`` (once); the seconds the compilation took (lowering
        included)."""
        if self.compiled is None:
            import jax

            start = time.perf_counter()
            lowered = jax.jit(self.fn).lower(*args)
            self.compiled = lowered.compile()
            self.compile_s = time.perf_counter() - start
            if self.barrier_timeout is not None:
                self.digest = hashlib.sha256(lowered.as_text().encode()).hexdigest()
        return self.compile_s

    def _agree(self, digest: str):
        import jax

        meeting = f"{self.name} compiled #{next(_MEETINGS)}"
        client = _client(self.name)
        client.key_value_set(f"jaxuvms/{meeting}/{jax.process_index()}", digest)
        barrier(meeting, self.barrier_timeout)
        differ = [p for p in range(jax.process_count()) if client.blocking_key_value_get(
            f"jaxuvms/{meeting}/{p}", int(self.barrier_timeout * 1000)) != digest]
        if differ:
            raise RuntimeError(f"{self.name}: process {jax.process_index()} compiled another "
                               f"program than process(es) {differ}; every process must run "
                               "the same command and versions")

    def __call__(self, *args):
        self.compile(*args)
        if self.barrier_timeout is not None:
            if self.digest is not None:  # the first call: the same program everywhere?
                self._agree(self.digest)
                self.digest = None
            barrier(f"{self.name} call #{next(_MEETINGS)}", self.barrier_timeout)
        return self.compiled(*args)


MEMBERS_AXIS = "members"


def member_sharding():
    """``NamedSharding`` of a member axis over a global mesh of every process's devices
    (``jax.make_mesh``, one axis ``"members"``, of type ``Auto``: the partitioner propagates
    the sharding and inserts the collectives): each device holds a contiguous block of rows.
    Used by the tuning ensemble on a cluster (``jaxuvms.studies.tuning``, "On a cluster")."""
    import jax

    mesh = jax.make_mesh((jax.device_count(),), (MEMBERS_AXIS,),
                         axis_types=(jax.sharding.AxisType.Auto,))  # the partitioner's choice
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(MEMBERS_AXIS))


def process_rows(sharding, n: int) -> range:
    """The rows of an ``n``-member axis sharded by ``sharding`` that this process's devices
    hold (one contiguous range); a ValueError names ``members`` unless ``n`` is a multiple of
    the mesh's devices."""
    devices = sharding.mesh.size
    if n % devices:
        raise ValueError(f"members: must be a multiple of the cluster's {devices} devices, "
                         f"got {n}")
    blocks = sorted((s[0].start or 0, n if s[0].stop is None else s[0].stop)
                    for s in sharding.addressable_devices_indices_map((n,)).values())
    if any(a[1] != b[0] for a, b in zip(blocks, blocks[1:])):
        raise ValueError(f"sharding: this process's rows {blocks} are not contiguous")
    return range(blocks[0][0], blocks[-1][1])


def global_members(tree, sharding, n: int):
    """The global arrays (``n`` members on axis 0, sharded by ``sharding``) of which ``tree``'s
    leaves hold this process's rows (``process_rows``):
    ``jax.make_array_from_process_local_data`` per leaf, no data sent between processes."""
    import jax

    return jax.tree_util.tree_map(
        lambda x: jax.make_array_from_process_local_data(sharding, x, (n, *x.shape[1:])), tree)
