"""``jaxuvms sweep --model M --task triangle|force`` and ``--model M --gains FILE`` (issue 15):
the Chapter 4 tasks carried over to a model (``studies.models.model_task``: on the seed's own
model at the seed's starts they are the seed's tasks; on bluerov2-alpha5 the stated rule), the
refusals made before any work (no arm, a singular start, another model's gains file), and tiny
sweeps on bluerov2-alpha5 end to end (slow: a closed loop on a Model compiles for about a
minute on a loaded 2-core CPU): finite metrics, the force task's contact, the manifest's task
and model, a refused resume of another task, a model's gains file accepted."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.cli import main
from jaxuvms.control import FC, TS
from jaxuvms.control.references import (
    FORCE_TASK_INITIAL_Q,
    TRIANGLE_TASK_INITIAL_Q,
    TRIANGLE_TASK_WAYPOINTS,
    force_task_approach,
    task_initial_zeta,
    triangle_task,
)
from jaxuvms.dynamics import chain, model_io, seed_model
from jaxuvms.dynamics.contact import penetration
from jaxuvms.dynamics.model import Model, Structure, model_params
from jaxuvms.studies.gains import save_gains
from jaxuvms.studies.models import ModelForceError, arm_reach, model_digest, model_task
from jaxuvms.studies.scenarios import TASKS, force_task_error
from jaxuvms.studies.sweep import SweepConfig, gains_digest, run_sweep

ROV = "bluerov2-alpha5"


@pytest.fixture(scope="module")
def rov():
    return model_io.load(ROV)


def _lonely():
    st = Structure("lonely-rov", "floating", ("vehicle",), (), (), ("none",), (None,))
    return Model(st, model_params(st, mass=[10.0], inertia=[np.eye(3)]))


def test_arm_reach_is_the_stretched_arm():
    """The seed's L1 + L2 + L3 (Table 3.1); the bench arm stands straight up at zero, so its
    tool's distance from the first joint (at the origin) is its reach; no arm: 0."""
    np.testing.assert_allclose(arm_reach(seed_model()), 0.3 + 0.4 + 0.4, rtol=1e-12)
    bench = model_io.load("ax12-bench")
    tool = np.asarray(chain.end_effector_position(bench, jnp.zeros(4)))
    np.testing.assert_allclose(arm_reach(bench), np.linalg.norm(tool), rtol=1e-12)
    assert arm_reach(_lonely()) == 0.0


def test_on_the_seed_model_the_tasks_are_the_seeds():
    """model_task(seed_model(), ...) from the seed tasks' starts: the same references, plane,
    desired force, error, controllers, horizon and weights as scenarios.TASKS."""
    m = seed_model()
    tri = model_task(m, "triangle", np.asarray(task_initial_zeta(TRIANGLE_TASK_INITIAL_Q)))
    np.testing.assert_allclose(tri.reference.waypoints, TRIANGLE_TASK_WAYPOINTS, atol=1e-12)
    force = model_task(m, "force", np.asarray(task_initial_zeta(FORCE_TASK_INITIAL_Q)))
    for k in (0, 1234, 4999, 9000, 12000):
        for ours, seed in ((tri.reference(k, 2e-3), triangle_task(k, 2e-3)),
                           (force.reference(k, 1e-3), force_task_approach(k, 1e-3))):
            for a, b in zip(ours, seed):
                np.testing.assert_allclose(a, b, atol=1e-12)
    plane, seed_plane = force.contact_params(), TASKS["force"].contact_params()
    for x in ([0.0, 0.7, -0.79], [0.3, -0.2, -0.805], [1.0, 2.0, -0.8]):
        np.testing.assert_allclose(penetration(plane, jnp.asarray(x)),
                                   penetration(seed_plane, jnp.asarray(x)), atol=1e-15)
    assert force.describe()["f_d"] == 200.0
    ref, y, f = force_task_approach(7000, 2e-3), jnp.asarray([0.01, 0.7, -0.79]), \
        jnp.asarray([0.0, 0.0, 150.0])
    for k in (100, 7000):
        np.testing.assert_array_equal(force.error(k, 2e-3, ref, y, f),
                                      force_task_error(k, 2e-3, ref, y, f))
    for name, ours in (("triangle", tri), ("force", force)):
        seed = TASKS[name]
        assert (ours.controllers, ours.duration, ours.max_dt, ours.weights,
                ours.coordinates) == (seed.controllers, seed.duration, seed.max_dt,
                                      seed.weights, seed.coordinates)


def test_bluerov2_alpha5_tasks_follow_the_stated_rule(rov):
    """From zero: both references start on the tool; the triangle's sides are the seed's
    0.1, 0.1, 0.1 sqrt 2 m times arm_reach / 1.1, the first straight up, the second
    horizontal towards the vehicle; the plane lies 0.3 m times the scale above the tool, the
    desired force is FC.params_for's and the error's last entry is f_d - f_n while holding."""
    zeta0 = jnp.zeros(10)
    x0 = np.asarray(chain.end_effector_position(rov, zeta0))
    scale = arm_reach(rov) / 1.1
    tri = model_task(rov, "triangle")
    w = np.asarray(tri.reference.waypoints)
    np.testing.assert_allclose(w[0], x0, atol=1e-15)
    np.testing.assert_allclose(w[-1], x0, atol=1e-15)
    sides = np.linalg.norm(np.diff(w, axis=0), axis=1)
    np.testing.assert_allclose(sides, 0.1 * scale * np.array([1, 1, math.sqrt(2)]), rtol=1e-12)
    np.testing.assert_allclose(w[1] - w[0], [0.0, 0.0, -0.1 * scale], atol=1e-12)
    back = w[2] - w[1]
    assert abs(back[2]) < 1e-12 and np.dot(back[:2], -x0[:2]) > 0.99 * 0.1 * scale * \
        np.linalg.norm(x0[:2])  # towards the vehicle's origin
    np.testing.assert_array_equal(tri.initial_zeta(jnp.float64), zeta0)
    force = model_task(rov, "force")
    plane = force.contact_params()
    np.testing.assert_allclose(penetration(plane, jnp.asarray(x0)), -0.3 * scale, rtol=1e-12)
    np.testing.assert_allclose(force.reference(0, 1e-3).pos, x0, atol=1e-15)
    f_d = float(FC.params_for(rov).f_d[2])
    assert force.error == ModelForceError(f_d) and 10.0 < f_d < 16.0
    ref, y, f_ee = force.reference(0, 1e-3), jnp.asarray(x0), jnp.asarray([0.0, 0.0, 4.0])
    holding = np.asarray(force.error(6000, 2e-3, ref, y, f_ee))  # t = 12 s
    np.testing.assert_allclose(holding[3], f_d - 4.0, rtol=1e-12)
    assert np.asarray(force.error(100, 2e-3, ref, y, f_ee))[3] == 0.0
    with pytest.raises(ValueError, match=r"start: expected 10 finite numbers.*axis_e"):
        model_task(rov, "triangle", np.zeros(9))


def test_a_model_without_an_arm_or_at_a_singular_start_is_refused():
    for task in ("triangle", "force"):
        with pytest.raises(ValueError, match="model: model 'lonely-rov' has no joints"):
            model_task(_lonely(), task)
    model_task(_lonely(), "joint")  # the joint task needs no arm
    with pytest.raises(ValueError, match="start: the tool of model 'ax12-bench' is at a "
                                         "singularity"):
        model_task(model_io.load("ax12-bench"), "triangle")  # straight up at zero
    with pytest.raises(ValueError, match="model: model 'lonely-rov' has no joints"):
        run_sweep(SweepConfig(task="force", members=2, duration=0.01), model=_lonely())


def test_sweep_cli_refuses_a_model_without_an_arm_before_any_work(tmp_path, capsys):
    path = tmp_path / "lonely.toml"
    model_io.save(_lonely(), path)
    out = tmp_path / "sweep"
    assert main(["sweep", "--model", str(path), "--task", "triangle", "--members", "2",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0] == (
        f"jaxuvms sweep: error: --model {path} --task triangle: model: model 'lonely-rov' has "
        f"no joints (n = 0, no arm): the task-space and force controllers move an end-effector "
        f"on an arm")
    assert not out.exists()


def test_sweep_cli_refuses_another_models_gains_naming_both(tmp_path, capsys, rov):
    bench = model_io.load("ax12-bench")
    theirs = save_gains(tmp_path / "bench.json", {"TS": TS.params_for(bench)}, model=bench)
    seeds = save_gains(tmp_path / "seed.json", {"TS": TS.default_params()})
    out = tmp_path / "sweep"
    args = ["sweep", "--model", ROV, "--task", "triangle", "--controller", "TS", "--members",
            "2", "--duration", "0.01", "--out", str(out), "--gains"]
    assert main(args + [str(theirs)]) == 2
    err = capsys.readouterr().err
    assert f"model.name: {theirs} holds gains of model 'ax12-bench'" in err
    assert f"not of model '{ROV}' (sha256 {model_digest(rov)[:12]}...)" in err
    assert main(args + [str(seeds)]) == 2
    assert f"model: {seeds} holds gains of the seed (seed-uvms), not of model '{ROV}'" in \
        capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_triangle_sweep_with_a_models_gains_and_a_refused_resume_of_another_task(
        tmp_path, capsys, rov):
    """TS on the triangle carried over to bluerov2-alpha5, 2 members, 0.1 s, with a gains file
    written for the model (k_p 1.5 times params_for's): finite metrics, the manifest names the
    task, the model and the file's gains; a resume with --task force is refused naming the
    entries."""
    gains = TS.params_for(rov)
    gains = gains.replace(k_p=1.5 * gains.k_p)
    path = save_gains(tmp_path / "rov.json", {"TS": gains}, model=rov)
    out = tmp_path / "sweep"
    args = ["sweep", "--model", ROV, "--members", "2", "--chunk", "2", "--duration", "0.1",
            "--out", str(out)]
    assert main(args + ["--task", "triangle", "--controller", "TS", "--gains", str(path)]) == 0
    assert "TS: total ISE" in capsys.readouterr().out
    doc = json.loads((out / "manifest.json").read_text())["identity"]
    assert doc["config"]["task"] == "triangle"
    assert doc["model"] == {"name": ROV, "sha256": model_digest(rov)}
    assert doc["task"] == model_task(rov, "triangle").describe()
    assert doc["gains_sha256"]["TS"] == gains_digest(gains) != gains_digest(TS.params_for(rov))
    s = json.loads((out / "summary.json").read_text())
    assert list(s["controllers"]["TS"]["ise_per_coordinate_mean"]) == ["x_ee", "y_ee", "z_ee"]
    assert all(math.isfinite(v) and v > 0
               for v in s["controllers"]["TS"]["ise_per_coordinate_mean"].values())
    assert s["controllers"]["TS"]["failure"]["failures"] == 0
    assert main(args + ["--task", "force", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "config.task: folder has 'triangle', this run has 'force'" in err
    assert "task.name: folder has 'triangle', this run has 'force'" in err


@pytest.mark.slow
def test_force_sweep_on_bluerov2_alpha5_makes_contact():
    """FC on the force task carried over to bluerov2-alpha5, 2 members, 10.4 s at 2 ms (the
    10 s approach, then 0.4 s of pressing): finite metrics; both members press on the plane
    through the hold: off it the hold's error would be f_d at every step (IAE f_d times the
    hold), and each member's IAE is below half of that. (With the printed force gains, not
    scaled by the mass ratio, member 0 touched the plane near 8.96 s and fell off it, its
    error f_d throughout the hold: ``force.params_for``'s docstring.)"""
    rov = model_io.load(ROV)
    result = run_sweep(SweepConfig(task="force", members=2, chunk=2, duration=10.4, dt=2e-3),
                       model=rov, progress=False)
    m = result["members"]["FC"]
    f_d = model_task(rov, "force").describe()["f_d"]
    assert result["complete"] and not np.any(m["diverged"])
    assert np.all(np.isfinite(m["ise"])) and np.all(np.isfinite(m["rms_effort"]))
    hold = 0.4  # s: the 200 steps k with k dt >= 10 s, of 5200
    assert np.all(m["iae"][:, 3] < 0.5 * f_d * hold), m["iae"][:, 3]  # pressing, both
    assert np.all(m["ise"][:, 3] > 0)
    assert result["manifest"]["task"]["plane_point"] == model_task(rov, "force").describe()[
        "plane_point"]


def test_run_sweep_takes_only_a_task_built_for_its_model_and_task(rov):
    tri = model_task(rov, "triangle", np.full(10, 0.05))  # another start, from Python
    assert tri.describe()["start"] == [0.05] * 10
    config = SweepConfig(task="force", members=2, duration=0.01)
    with pytest.raises(ValueError, match=r"task: must be model_task\(model, 'force'\) of "
                                         r"model 'bluerov2-alpha5'"):
        run_sweep(config, model=rov, task=tri)
    with pytest.raises(ValueError, match=r"task: must be model_task\(model, 'triangle'\) of "
                                         r"model 'seed-uvms'"):
        run_sweep(SweepConfig(task="triangle", members=2, duration=0.01), model=seed_model(),
                  task=tri)
    with pytest.raises(ValueError, match=r"task: a ModelTask is for a model's sweep"):
        run_sweep(SweepConfig(task="triangle", members=2, duration=0.01), task=tri)


def test_the_force_report_names_the_models_setpoint():
    """The sweep report's force error is f_d - f_n with the task's own f_d: 200 N on the seed,
    FC.params_for's on a model (not the seed's 200 N)."""
    from jaxuvms.reports.sweep import force_setpoint, ise_units
    from jaxuvms.studies.scenarios import get_task

    task = model_task(model_io.load("bluerov2-alpha5"), "force")
    assert force_setpoint(get_task("force")) == 200.0
    assert force_setpoint(task) == pytest.approx(task.describe()["f_d"])
    assert force_setpoint(task) != 200.0
    assert f"{force_setpoint(task):g} N - f_n" in ise_units(task)["ise_f_n_hold"]


def test_start_by_coordinate_name_moves_a_task_off_a_singular_start():
    """``--start NAME=VALUE``: the bench arm, singular straight up, starts bent; coordinates not
    named stay 0."""
    from jaxuvms.cli.model import model_start

    bench = model_io.load("ax12-bench")
    start = model_start(bench, [("joint2", 0.6), ("joint3", -0.4)])
    np.testing.assert_array_equal(start, [0.0, 0.6, -0.4, 0.0])
    task = model_task(bench, "triangle", start)
    np.testing.assert_array_equal(task.initial_zeta(jnp.float64), start)
    assert model_start(bench, None) is None


@pytest.mark.parametrize("argv, message", [
    (["--start", "joint2=0.5"],
     "--start: only with --model other than seed-uvms (the seed's tasks start where the "
     "dissertation's do)"),
    (["--model", "ax12-bench", "--task", "triangle", "--start", "elbow=0.5"],
     "--start elbow=...: model 'ax12-bench' has the coordinates joint1, joint2, joint3, joint4"),
    (["--model", "ax12-bench", "--task", "triangle", "--start", "joint2=0.5", "joint2=0.1"],
     "--start: joint2 is named twice"),
    (["--model", "ax12-bench", "--task", "triangle", "--start", "joint1=0.3"],
     "--model ax12-bench --task triangle --start joint1=0.3: start: the tool of model "
     "'ax12-bench' is at a singularity"),
])
def test_sweep_start_errors_name_the_option_before_any_work(tmp_path, capsys, argv, message):
    out = tmp_path / "sweep"
    assert main(["sweep", "--members", "2", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxuvms sweep: error: {message}"), err
    assert not out.exists()


@pytest.mark.parametrize("value", ["joint2", "joint2=", "=0.5", "joint2=nan", "joint2=1e999"])
def test_sweep_start_values_are_checked_when_parsed(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as stop:
        main(["sweep", "--model", "ax12-bench", "--start", value, "--out", str(tmp_path / "s")])
    assert stop.value.code == 2
    assert "expected NAME=VALUE with a finite number" in capsys.readouterr().err
