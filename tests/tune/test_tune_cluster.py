"""Tuning on a ``jax.distributed`` cluster of local processes (issue 19, item 3).

The training ensemble is sharded over the global mesh of every process's devices
(``studies.cluster.member_sharding``); the reference is the one-process problem, built by the
unchanged path (no sharding), in a process of its own (run before the cluster's, or, for the
command, beside them):

- ``-m slow`` (every process compiles the checkpointed closed loop's gradient, minutes of CPU
  each: too long for the default suite): 2 processes, NN on 16 members over 0.2 s (decimation
  10): the defaults' loss and effort, the loss, aux and gradient at another point than the
  defaults, and the loss and aux at the defaults equal the one-process ones to 1e-12
  relative (the gradient at the defaults to 1e-11: ``assert_close``), and both processes
  hold the same (replicated) values, bit for bit; the same with 1 024 members on 4 processes;
- ``-m slow``: ``jaxuvms tune`` on 2 processes (2 Adam iterations, 1 s, no CMA-ES, no polish)
  writes the one-process gains file, process 1 (given its own ``--out``) writes nothing, and
  a ``--resume`` on the shared folder with one iteration more completes to the one-process
  resumed gains;
- ``-m slow``: in one process with 2 CPU devices (the partitioner's view of a 2-process
  mesh), with the gains copied per member (``objective._member_costs``) every all-reduce of
  the compiled gradient is in its entry computation, none inside a loop;
- ``studies.cluster.Program``, on 2 processes and a one-all-reduce program: ``-m slow``, a
  process reaching it 40 s after the other ends a plain ``jax.jit`` by Gloo's 30 s and not a
  ``Program``; and a program compiled otherwise on one process is refused (``-m slow``
  too: two processes' start-up alone is 15 s);
- default suite: tune's cluster options that do not go together and a ``--members`` the
  devices cannot share are refused before any work, and the memory check sizes a process's
  share of the members (in-process, nothing compiled).

Each process is ``python -m tests.tune.test_tune_cluster N I PORT OUT MEMBERS`` (``worker``),
``... program N I PORT OUT DELAY KIND`` (``program_worker``) or ``... collectives OUT``
(``collectives_worker``), with a deadline, killed in a ``finally``."""

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests import cluster_helpers
from tests.cluster_helpers import cluster_options, finish, free_port, kill, start

env = cluster_helpers.env  # the children's environment (a module-scoped fixture)

ROOT = Path(__file__).resolve().parents[2]
# s for each part of a run (the reference, the cluster): compiles dominate. 1800 s for all
# processes at once is what ended the 1 024-member, 4-process run in session 13 at load
# 25-136 (started 21:03, "process 0 ended without a Python error" at 21:34: this deadline's
# kill, the others then ended by JAX; docs/cluster.md)
DEADLINE = 3600
SMALL = {"controller": "NN", "held_out_members": 2, "duration": 0.2, "decimation": 10}
RTOL = 1e-12
CORNER_RTOL = 1e-11  # the gradient at the defaults, on the penalty's corner (assert_close)
# s without heartbeats before the coordinator declares a process dead: JAX's 100 s ended every
# process of three clusters at once here when the shared 2-core machine stalled (load 100)
HEARTBEAT = 600


def worker(argv):
    """Process ``I`` of ``N`` (N = 1: no cluster, the one-process reference): the problem on
    ``MEMBERS`` training members, its value and gradient at the defaults' z and at another z,
    saved by every process to ``OUT_<I>.npz``."""
    n, i, port, out, members = int(argv[0]), int(argv[1]), argv[2], argv[3], int(argv[4])
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxuvms.studies.cluster import join, leave, member_sharding

    if n > 1:
        join({"coordinator_address": f"127.0.0.1:{port}", "num_processes": n, "process_id": i,
              "heartbeat_timeout_seconds": HEARTBEAT})
    import jax.numpy as jnp

    from jaxuvms.studies.tuning.config import TuneConfig
    from jaxuvms.studies.tuning.evaluation import tuning_ensembles
    from jaxuvms.studies.tuning.objective import compiled_functions, make_problem
    from jaxuvms.studies.tuning.space import z_from_params

    config = TuneConfig(members=members, **SMALL).validate()
    sharding = member_sharding() if n > 1 else None
    _, train, _ = tuning_ensembles(config.members, config.held_out_members, sharding=sharding)
    problem = make_problem(config, train, jnp.float64, sharding=sharding)
    _, grad = compiled_functions(problem)
    z0 = jnp.asarray(z_from_params(problem.space, problem.base))
    z1 = z0 + 0.3 * jnp.asarray(np.random.default_rng(7).normal(size=z0.shape))
    saved = {"ref_loss": problem.ref_loss, "ref_effort": problem.ref_effort}
    for name, z in (("z0", z0), ("z1", z1)):
        (loss, aux), g = grad(z)
        saved.update({f"{name}_loss": loss, f"{name}_grad": g,
                      **{f"{name}_{k}": v for k, v in aux.items()}})
    np.savez(f"{out}_{i}.npz", **{k: np.asarray(v) for k, v in saved.items()})
    if n > 1:
        leave()


def run_workers(tmp_path, env, members, n):
    """The one-process reference, then the ``n``-process cluster, each within ``DEADLINE``;
    their saved arrays (reference, [process 0, ...]). One after the other, so that the
    cluster's processes, which compile the same programs at once, do not share the cores with
    the reference's compile as well."""
    env = {**env, "PYTHONPATH": str(ROOT)}

    def run(name, size):
        port = free_port()
        logs = [tmp_path / f"{name}{i}.log" for i in range(size)]
        procs = []
        try:
            procs = [start([str(size), str(i), str(port), str(tmp_path / name), str(members)],
                           log, env, module="tests.tune.test_tune_cluster")
                     for i, log in enumerate(logs)]
            codes = finish(procs, time.monotonic() + DEADLINE)
        finally:
            kill(procs)
        assert codes == [0] * size, "\n".join(log.read_text() for log in logs)

    run("single", 1)
    run("cluster", n)

    def load(path):
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    return load(tmp_path / "single_0.npz"), [load(tmp_path / f"cluster_{i}.npz")
                                             for i in range(n)]


def assert_close(cluster, single):
    """Every saved array within ``RTOL`` of the reference, norm-wise (``|a - b| <= RTOL |b|``),
    but the gradient at the defaults within ``CORNER_RTOL``: there the effort ratios are 1 to
    rounding, so the slope of the penalty's rounded corner (``effort_penalty``) is rounding
    noise that the members' summation order changes, of one absolute size in every entry
    (the tuning package's docstring, "Loss"); at the other point it is not."""
    assert sorted(cluster) == sorted(single)
    for k in single:
        err = np.linalg.norm(np.ravel(cluster[k] - single[k]))
        rtol = CORNER_RTOL if k == "z0_grad" else RTOL
        assert err <= rtol * np.linalg.norm(np.ravel(single[k])), (k, err, single[k])


@pytest.mark.slow  # each process compiles the checkpointed gradient: [16-2] 25.6 min at load
# 13-16 (the reference beside the cluster), [1024-4] 22.5 min at load 9-16 (after it)
@pytest.mark.parametrize("members, n", [(16, 2), (1024, 4)])
def test_loss_and_gradient_on_a_cluster_equal_one_process(tmp_path, env, members, n):
    single, cluster = run_workers(tmp_path, env, members, n)
    assert single["z0_grad"].ndim == 1 and np.all(np.isfinite(single["z0_grad"]))
    assert np.linalg.norm(single["z0_grad"]) > 0 and single["z1_loss"] != single["z0_loss"]
    assert abs(float(single["z0_ise_loss"]) - 1.0) < 1e-12  # the defaults are the loss unit
    for saved in cluster:
        assert_close(saved, single)
        for k in saved:  # replicated: every process holds the same numbers
            np.testing.assert_array_equal(saved[k], cluster[0][k], err_msg=k)


# ------------------------------------------------------------------ the command

@pytest.mark.parametrize("argv, message", [
    (["--coordinator", "127.0.0.1:1234"], "--coordinator: also needs --num-processes, "
                                          "--process-id (all three, or --cluster auto)"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"],
     "--process-id: must be in [0, 1] (--num-processes 2), got 2"),
    (["--cluster", "auto", "--num-processes", "2"], "--cluster auto: detects --coordinator"),
])
def test_tune_refuses_cluster_options_that_do_not_go_together(tmp_path, capsys, monkeypatch,
                                                             argv, message):
    """The sweep's checks (``cli.cluster.cluster_request``), before joining or any work."""
    import jaxuvms.cli.tune as tune
    from jaxuvms.cli import main

    monkeypatch.setattr(tune, "join", lambda request: pytest.fail("joined"))
    monkeypatch.setattr(tune, "run_tune", lambda *a, **k: pytest.fail("ran"))
    assert main(["tune", "--out", str(tmp_path / "out"), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


class FourDevices:
    """What ``process_rows`` reads of a sharding: a mesh of 4 devices, of which this process
    holds the first block of rows (process 0 of a 4-process cluster on CPU)."""

    class mesh:
        size = 4

    @staticmethod
    def addressable_devices_indices_map(shape):
        return {"device 0": (slice(0, shape[0] // 4),)}


def test_tune_on_a_cluster_refuses_members_the_devices_cannot_share(tmp_path, capsys,
                                                                     monkeypatch):
    """``--members`` not a multiple of the cluster's devices: status 2 naming it, before any
    work (the cluster faked: ``join`` a no-op, ``FourDevices``)."""
    import jaxuvms.cli.tune as tune
    from jaxuvms.cli import main

    monkeypatch.setattr(tune, "join", lambda request: None)
    monkeypatch.setattr(tune, "member_sharding", lambda: FourDevices)
    monkeypatch.setattr(tune, "run_tune", lambda *a, **k: pytest.fail("ran"))
    assert main(["tune", "--members", "10", "--out", str(tmp_path / "out"),
                 *cluster_options(1234, 2, 0)]) == 2
    assert ("--members: must be a multiple of the cluster's 4 devices, got 10"
            in capsys.readouterr().err)


def test_the_memory_check_sizes_what_a_process_holds(tmp_path, capsys, monkeypatch):
    """On a cluster each process holds its share of the training members (the member axis is
    sharded), so the gradient's estimate is that of its rows: 4000 members on 4 devices are
    sized as 1000, which fit under a limit that 4000 exceed; under a limit below the share
    the refusal names it. In-process, nothing compiled (a faked 4-device sharding)."""
    import jaxuvms.cli.tune as tune
    from jaxuvms import argtypes
    from jaxuvms.cli import main
    from jaxuvms.studies.tuning.config import TuneConfig, memory_estimate

    config = TuneConfig(controller="NN", members=4000, held_out_members=2, duration=1.0)
    share = memory_estimate(config, held_members=1000)["gradient"]
    assert share == memory_estimate(TuneConfig(controller="NN", members=1000,
                                               duration=1.0))["gradient"]
    assert memory_estimate(config)["gradient"] == pytest.approx(4 * share)
    monkeypatch.setattr(argtypes, "memory_limit", lambda: 2 * share)
    with pytest.raises(ValueError, match=r"members x duration: the gradient needs .* for 4000 "
                                         r"members x 1 s"):
        config.validate()
    assert config.validate(held_members=1000) is config

    ran = []
    monkeypatch.setattr(tune, "join", lambda request: None)
    monkeypatch.setattr(tune, "member_sharding", lambda: FourDevices)
    monkeypatch.setattr(tune, "run_tune", lambda configs, *a, **k: ran.append(configs) or 1 / 0)
    argv = ["tune", "--controller", "NN", "--members", "4000", "--duration", "1", "--out",
            str(tmp_path / "out")]
    with pytest.raises(ZeroDivisionError):  # reached the work: the share fits
        main([*argv, *cluster_options(1234, 4, 0)])
    assert [c.members for c in ran[0]] == [4000]
    assert main(argv) == 2  # one process holds all 4000: refused
    assert "for 4000 members x 1 s" in capsys.readouterr().err
    monkeypatch.setattr(argtypes, "memory_limit", lambda: 0.5 * share)
    assert main([*argv, *cluster_options(1234, 4, 0)]) == 2
    err = capsys.readouterr().err
    assert ("for 4000 members (1000 on this process) x 1 s at decimation 100; use fewer "
            "--members, more processes or a shorter --duration") in err, err
    assert len(ran) == 1


# ------------------------------------------------------------------ the command, -m slow

TUNE = ["tune", "--controller", "NN", "--members", "4", "--held-out-members", "2", "--duration",
        "1", "--method", "adam", "--cmaes-budget", "0", "--polish-iterations", "0"]


def run_tune_cluster(tmp_path, env, outs, extra, name):
    """``jaxuvms tune`` on a one-process run (``outs[0]``) and a 2-process cluster
    (``outs[1]``, ``outs[2]``: each process's --out), all at once; the logs."""
    port = free_port()
    argvs = [TUNE + ["--out", str(outs[0]), *extra]] + [
        TUNE + ["--out", str(outs[1 + i]), *extra, *cluster_options(port, 2, i),
                "--heartbeat-timeout", str(HEARTBEAT)]
        for i in range(2)]
    logs = [tmp_path / f"{name}{k}.log" for k in range(3)]
    procs = []
    try:
        procs = [start(a, log, env) for a, log in zip(argvs, logs)]
        codes = finish(procs, time.monotonic() + 2 * DEADLINE)
    finally:
        kill(procs)
    texts = [log.read_text() for log in logs]
    assert codes == [0, 0, 0], "\n".join(texts)
    return texts


def assert_same_gains(a, b):
    import jax

    from jaxuvms.studies.gains import load_gains

    ga, gb = load_gains(a / "gains.json")["NN"], load_gains(b / "gains.json")["NN"]
    for x, y in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-10)


@pytest.mark.slow  # 29.3 min at load 2-15
def test_tune_command_on_two_processes(tmp_path, env):
    """2 Adam iterations: the cluster's gains file equals the one-process one and process 1,
    given a folder of its own, writes nothing there; then ``--resume --iterations 3`` on one
    shared folder (process 0's) continues the saved Adam state to the one-process resumed
    gains."""
    single, shared, own = tmp_path / "single", tmp_path / "shared", tmp_path / "own"
    texts = run_tune_cluster(tmp_path, env, (single, shared, own), ["--iterations", "2"], "t")
    assert_same_gains(shared, single)
    assert sorted(p.name for p in shared.iterdir()) == sorted(p.name for p in single.iterdir())
    assert list(own.iterdir()) == [], list(own.iterdir())
    assert "tune: process 1 of 2 done; process 0 writes" in texts[2], texts[2]
    assert "wrote" not in texts[2] and "  wrote " in texts[1], texts[1]

    texts = run_tune_cluster(tmp_path, env, (single, shared, shared),
                             ["--iterations", "3", "--resume"], "r")
    for text in texts:
        assert "tune NN adam: 3/3 iterations" in text, text  # resumed at 2: one more
        assert "tune NN adam: 1/3" not in text, text
    with np.load(shared / "NN_adam_state.npz") as z:
        assert int(z["iteration"]) == 3
    assert_same_gains(shared, single)


# ------------------------------------------------------------------ a program's first call

def program_worker(argv):
    """Process ``I`` of ``N``: ``c K sum(x)`` over a member axis sharded over the cluster (one
    all-reduce), x = 0, 1, ..., 4N - 1, c = 1 a host value (as tuning's z); process 1 waits ``DELAY`` s before it compiles (a
    slower compile); ``KIND``: ``program`` (``studies.cluster.Program``), ``jit`` (a plain
    ``jax.jit``) or ``differ`` (a ``Program`` whose constant K is another on process 1).
    Saves the sum to ``OUT_<I>.npy``."""
    n, i, port, out = int(argv[0]), int(argv[1]), argv[2], argv[3]
    delay, kind = float(argv[4]), argv[5]
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxuvms.studies.cluster import (
        Program,
        global_members,
        join,
        leave,
        member_sharding,
        process_rows,
    )

    join({"coordinator_address": f"127.0.0.1:{port}", "num_processes": n, "process_id": i,
          "heartbeat_timeout_seconds": 10, "shutdown_timeout_seconds": 10})
    sharding = member_sharding()
    rows = process_rows(sharding, 4 * n)
    x = global_members(np.arange(rows.start, rows.stop, dtype=np.float64), sharding, 4 * n)
    k = 3.0 if kind == "differ" and i == 1 else 2.0
    if i == 1:
        time.sleep(delay)
    fn = (jax.jit if kind == "jit" else lambda f: Program(f, "test sum", 120))(
        lambda c, x: c * k * jnp.sum(x))
    np.save(f"{out}_{i}.npy", np.asarray(fn(np.asarray(1.0), x)))
    leave()


def run_programs(tmp_path, env, n, delay, kind):
    """``program_worker`` on ``n`` processes; (exit codes, logs, sums or None)."""
    port = free_port()
    env = {**env, "PYTHONPATH": str(ROOT)}
    procs = []
    try:
        procs = [start(["program", str(n), str(i), str(port), str(tmp_path / "sum"), str(delay),
                        kind], tmp_path / f"p{i}.log", env, module="tests.tune.test_tune_cluster")
                 for i in range(n)]
        codes = finish(procs, time.monotonic() + 240)
    finally:
        kill(procs)
    logs = "\n".join((tmp_path / f"p{i}.log").read_text() for i in range(n))
    sums = [np.load(tmp_path / f"sum_{i}.npy") if (tmp_path / f"sum_{i}.npy").exists() else None
            for i in range(n)]
    return codes, logs, sums


@pytest.mark.slow  # 2 processes: 15 s at load 4, 36 s at load 20
def test_a_program_compiled_otherwise_on_one_process_is_refused(tmp_path, env):
    """Two processes whose programs differ (another constant on process 1): each names the
    other after compiling, before any call."""
    codes, logs, sums = run_programs(tmp_path, env, 2, 0, "differ")
    assert codes[0] != 0 and codes[1] != 0, logs
    assert "test sum: process 0 compiled another program than process(es) [1]" in logs, logs
    assert "test sum: process 1 compiled another program than process(es) [0]" in logs, logs
    assert sums == [None, None]


@pytest.mark.slow  # 2 x 2 processes, one waiting 40 s: 173 s at load 20
def test_a_program_waits_for_a_process_compiling_over_gloo_s_30_s(tmp_path, env):
    """Process 1 reaches the program 40 s after process 0. A plain ``jax.jit`` enters the
    all-reduce at once and Gloo ends process 0 after its 30 s (the defect seen in the tune
    command: ``docs/cluster.md``); a ``Program`` waits at the barrier and both return the sum
    2 (0 + 1 + ... + 7) = 56."""
    for kind in ("jit", "program"):
        (tmp_path / kind).mkdir()
    codes, logs, _ = run_programs(tmp_path / "jit", env, 2, 40, "jit")
    assert codes[0] != 0 and "DEADLINE_EXCEEDED" in logs, logs
    codes, logs, sums = run_programs(tmp_path / "program", env, 2, 40, "program")
    assert codes == [0, 0], logs
    assert [float(s) for s in sums] == [56.0, 56.0]


# ------------------------------------------------------------------ the gradient's collectives

def all_reduces(hlo: str) -> dict:
    """The number of all-reduce instructions in each computation of an HLO module's text
    (the entry computation's name starts with ``ENTRY``)."""
    where, computation = {}, None
    for line in hlo.splitlines():
        if line[:1].strip() and line.rstrip().endswith("{"):
            computation = line.split("(")[0].strip()
        if "all-reduce(" in line or "all-reduce-start(" in line:
            where[computation] = where.get(computation, 0) + 1
    return where


def collectives_worker(argv):
    """One process with 2 CPU devices (``XLA_FLAGS``; the partitioner sees the mesh it sees on
    a 2-process cluster): ``SMALL``'s problem on 4 members sharded over both and its compiled
    gradient as tune runs it; saves its all-reduces per computation (JSON) to ``OUT.npz``."""
    out = argv[0]
    import jax

    jax.config.update("jax_enable_x64", True)
    import json

    import jax.numpy as jnp

    from jaxuvms.studies.cluster import member_sharding
    from jaxuvms.studies.tuning.config import TuneConfig
    from jaxuvms.studies.tuning.evaluation import tuning_ensembles
    from jaxuvms.studies.tuning.objective import compiled_functions, make_problem
    from jaxuvms.studies.tuning.space import z_from_params

    assert jax.device_count() == 2, jax.devices()
    config = TuneConfig(members=4, **SMALL).validate()
    sharding = member_sharding()
    _, train, _ = tuning_ensembles(config.members, config.held_out_members, sharding=sharding)
    problem = make_problem(config, train, jnp.float64, sharding=sharding, barrier_timeout=None)
    _, grad = compiled_functions(problem)
    grad.compile(jnp.asarray(z_from_params(problem.space, problem.base)))
    np.savez(out, all_reduces=json.dumps(all_reduces(grad.program.compiled.as_text())))


@pytest.mark.slow  # one compile of the checkpointed gradient
def test_the_gradient_on_a_sharded_ensemble_all_reduces_once(tmp_path, env):
    """With the gains copied per member (``objective._member_costs``) every all-reduce of the
    compiled gradient on a sharded ensemble is in its entry computation, after the loops, none
    inside one (where it would run at every step, a Gloo round trip each on a CPU cluster;
    docs/cluster.md, "Tuning on a cluster"). Passed in 7.3 min at load 9-12. Its values: the
    cluster tests above."""
    import json

    env = {**env, "PYTHONPATH": str(ROOT),
           "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    procs = []
    try:
        procs = [start(["collectives", str(tmp_path / "hlo.npz")], tmp_path / "c.log", env,
                       module="tests.tune.test_tune_cluster")]
        codes = finish(procs, time.monotonic() + DEADLINE)
    finally:
        kill(procs)
    assert codes == [0], (tmp_path / "c.log").read_text()
    with np.load(tmp_path / "hlo.npz") as z:
        where = json.loads(str(z["all_reduces"]))
    assert where and all(c.startswith("ENTRY") for c in where), where


if __name__ == "__main__":
    if sys.argv[1] == "program":
        program_worker(sys.argv[2:])
    elif sys.argv[1] == "collectives":
        collectives_worker(sys.argv[2:])
    else:
        worker(sys.argv[1:])
