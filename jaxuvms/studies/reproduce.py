"""``jaxuvms reproduce`` as one study: the Chapter 3 joint task (``joint_task``), the simulated
Chapter 5 bench (``bench``) and the Chapter 4 tasks (``tasks``), each optional but the first;
``jaxuvms.reports.reproduce`` writes the result.

The study is a list of stages (one per joint-task controller, the bench, one per triangle
mapping, the force task), run in that order under one progress phase. With a run store
(``run_store.PieceStore``, ``reproduce_store``) each stage's result is saved when it ends, so
an interrupted run continued with ``resume`` recomputes only the stages it had not finished,
and the same inputs give the same report whether or not the run was interrupted.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import jax.numpy as jnp

from jaxuvms import __version__
from jaxuvms.studies.bench import run_bench
from jaxuvms.studies.gains import load_gains
from jaxuvms.studies.joint_task import JointTaskConfig, joint_task_result, run_joint_controller
from jaxuvms.studies.progress import phase
from jaxuvms.studies.run_store import PieceStore
from jaxuvms.studies.tasks import (
    TRIANGLE_CONTROLLERS,
    TasksConfig,
    run_force_task,
    run_triangle_mapping,
    tasks_result,
)

BENCH_DURATION = 20.0  # s of the simulated bench, the Sec. 5.5 trajectory
FORMAT = "jaxuvms-reproduce/1"


def reproduce_identity(joint: JointTaskConfig, tasks: TasksConfig | None, bench: bool,
                       dtype) -> dict:
    """What identifies a reproduce run's results (its manifest, compared on resume): the
    package version, the precision, both configurations, the gains file's SHA-256."""
    gains = None
    if joint.gains_file is not None:
        gains = hashlib.sha256(Path(joint.gains_file).read_bytes()).hexdigest()
    return {"format": FORMAT, "jaxuvms": __version__, "dtype": jnp.dtype(dtype).name,
            "joint_task": {**dataclasses.asdict(joint), "controllers": list(joint.controllers),
                           "gains_file": None if gains is None else "given",
                           "gains_sha256": gains},
            "bench": {"duration": BENCH_DURATION} if bench else None,
            "tasks": None if tasks is None else {**dataclasses.asdict(tasks),
                                                 "mismatches": list(tasks.mismatches)}}


def reproduce_store(out, joint: JointTaskConfig, tasks: TasksConfig | None, bench: bool,
                    dtype, resume: bool) -> PieceStore:
    """The run store of a reproduce run in ``out`` (``OUT/manifest.json``, ``OUT/pieces``);
    with ``resume``, a folder of another run is refused here, naming each differing entry,
    before anything is compiled."""
    return PieceStore(Path(out), reproduce_identity(joint, tasks, bench, dtype), resume)


def run_reproduce(joint: JointTaskConfig, tasks: TasksConfig | None = None, bench: bool = True,
                  dtype=jnp.float64, store: PieceStore | None = None,
                  progress: bool = True) -> dict:
    """``{"joint_task", "bench", "tasks"}``: the joint task's result (``run_joint_task``), the
    bench's (``run_bench`` over ``BENCH_DURATION``, or None without ``bench``) and the Chapter 4
    tasks' (``run_tasks``, or None without ``tasks``), all in ``dtype``. ``store``: save each
    stage as it ends and read back those already saved (module docstring)."""
    joint.validate()
    if tasks is not None:
        tasks.validate()
    file_gains = load_gains(joint.gains_file, dtype) if joint.gains_file else {}
    stages = [(f"joint_task_{name}",
               lambda name=name: run_joint_controller(name, joint, dtype, file_gains))
              for name in joint.controllers]
    if bench:
        stages.append(("bench", lambda: run_bench(duration=BENCH_DURATION, dtype=dtype)))
    if tasks is not None:
        stages += [(f"triangle_{label}", lambda label=label: run_triangle_mapping(
            label, tasks, dtype)) for label in TRIANGLE_CONTROLLERS]
        stages.append(("force", lambda: run_force_task(tasks, dtype)))

    done = {}
    for name, _ in stages:
        saved = None if store is None else store.load(name)
        if saved is not None:
            done[name] = saved
    bar = phase("reproduce", len(stages), "stages", len(done), progress)
    with bar:
        for name, run in stages:
            if name in done:
                continue
            done[name] = run()  # compiles, then runs
            if store is not None:
                store.save(name, done[name])
            bar.update(info=f"{name} done")

    joint_runs = [r for name in joint.controllers for r in done[f"joint_task_{name}"]]
    task_runs = None if tasks is None else [
        r for label in TRIANGLE_CONTROLLERS for r in done[f"triangle_{label}"]] + done["force"]
    return {"joint_task": joint_task_result(joint, joint_runs, dtype),
            "bench": done["bench"] if bench else None,
            "tasks": None if tasks is None else tasks_result(tasks, task_runs, dtype)}
