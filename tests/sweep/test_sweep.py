"""Sweep engine: member i is the same whatever the batch, chunking, device count or process
split; an interrupted sweep resumed ends identical; foreign folders are refused.

One controller (BS, the quickest to compile), 300 steps, <= 8 members; the closed loops compiled
here are shared by the tests through module fixtures and the engine's function cache."""

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import BS
from jaxuvms.studies.sweep import MEMBER_FIELDS, SweepConfig, assigned_chunks, run_sweep
from jaxuvms.studies.uncertainty import default_spec

SPEC = default_spec(seed=3)
CONFIG = SweepConfig(controllers=("BS",), members=8, duration=0.3, chunk=8)


def assert_members_close(a, b, rtol=1e-9):
    for key in MEMBER_FIELDS + ("indices", "unit"):
        if a[key].dtype.kind == "f":
            np.testing.assert_allclose(a[key], b[key], rtol=rtol, atol=1e-300, err_msg=key)
        else:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.fixture(scope="module")
def batch8():
    res = run_sweep(CONFIG, SPEC, progress=False)
    assert res["complete"]
    return res["members"]["BS"]


@pytest.fixture(scope="module")
def chunked():
    return run_sweep(SweepConfig(**{**CONFIG.__dict__, "chunk": 1}), SPEC,
                     progress=False)["members"]["BS"]


def test_members_do_not_depend_on_batch_or_chunking(batch8, chunked):
    assert batch8["ise"].shape == (8, 9) and not batch8["diverged"].any()
    assert np.all(batch8["ise"][:, 6:] > 0)
    assert np.unique(batch8["ise"][:, 8]).size == 8  # the members differ
    assert_members_close(chunked, batch8)


def test_interrupted_sweep_resumes_to_identical_results(tmp_path, chunked):
    config = SweepConfig(**{**CONFIG.__dict__, "chunk": 1, "members": 5})
    out = tmp_path / "sweep"
    first = run_sweep(config, SPEC, out=out, max_chunks=2, progress=False)
    assert not first["complete"] and first["members"]["BS"]["indices"].tolist() == [0, 1]
    assert len(list((out / "chunks" / "BS").glob("chunk_*.npz"))) == 2
    with pytest.raises(ValueError, match="already holds a sweep"):
        run_sweep(config, SPEC, out=out, progress=False)
    resumed = run_sweep(config, SPEC, out=out, resume=True, progress=False)
    assert resumed["complete"]
    direct = run_sweep(config, SPEC, progress=False)["members"]["BS"]
    for key in MEMBER_FIELDS:  # same compiled function, same inputs: bit for bit
        np.testing.assert_array_equal(resumed["members"]["BS"][key], direct[key], err_msg=key)
    assert_members_close(direct, {k: v[:5] for k, v in chunked.items()})


def test_workers_give_the_same_members_and_stop_cleanly(tmp_path, chunked, monkeypatch):
    """Chunks run on two threads at once: same members bit for bit; a chunk that fails stops
    the sweep with its error, the chunks before it are saved, and a resume completes it."""
    config = SweepConfig(**{**CONFIG.__dict__, "chunk": 1, "members": 6})
    direct = run_sweep(config, SPEC, progress=False)["members"]["BS"]
    threaded = run_sweep(config, SPEC, progress=False, workers=2)
    assert threaded["timing"]["workers"] == 2
    for key in MEMBER_FIELDS:
        np.testing.assert_array_equal(threaded["members"]["BS"][key], direct[key], err_msg=key)

    import jaxuvms.studies.sweep as sweep

    real = sweep.sample_ensemble

    def failing(spec, indices, *args, **kwargs):
        if 3 in indices:
            raise RuntimeError("member 3 fails")
        return real(spec, indices, *args, **kwargs)

    monkeypatch.setattr(sweep, "sample_ensemble", failing)
    out = tmp_path / "sweep"
    with pytest.raises(RuntimeError, match="member 3 fails"):
        run_sweep(config, SPEC, out=out, progress=False, workers=2)
    saved = {p.name for p in (out / "chunks" / "BS").glob("chunk_*.npz")}
    assert {f"chunk_{c:06d}.npz" for c in (0, 1, 2)} <= saved
    assert "chunk_000003.npz" not in saved
    monkeypatch.setattr(sweep, "sample_ensemble", real)
    resumed = run_sweep(config, SPEC, out=out, resume=True, progress=False, workers=2)
    assert resumed["complete"]
    for key in MEMBER_FIELDS:
        np.testing.assert_array_equal(resumed["members"]["BS"][key], direct[key], err_msg=key)
    with pytest.raises(ValueError, match=r"workers: must be an integer in \[1, 64\]"):
        run_sweep(config, SPEC, progress=False, workers=0)


def test_resume_refuses_a_different_sweep(tmp_path):
    config = SweepConfig(**{**CONFIG.__dict__, "chunk": 1, "members": 3})
    out = tmp_path / "sweep"
    run_sweep(config, SPEC, out=out, max_chunks=1, progress=False)
    longer = SweepConfig(**{**config.__dict__, "duration": 0.4})
    with pytest.raises(ValueError, match=r"config\.duration: folder has 0\.3"):
        run_sweep(longer, SPEC, out=out, resume=True, progress=False)
    with pytest.raises(ValueError, match=r"spec\.seed"):
        run_sweep(config, default_spec(seed=4), out=out, resume=True, progress=False)
    other = BS.default_params(jnp.float64).replace(lambda1=jnp.asarray(40.0))
    with pytest.raises(ValueError, match=r"gains_sha256\.BS"):
        run_sweep(config, SPEC, gains={"BS": other}, out=out, resume=True, progress=False)


def test_gains_reach_the_controller(chunked):
    config = SweepConfig(**{**CONFIG.__dict__, "chunk": 1, "members": 2})
    softer = BS.default_params(jnp.float64).replace(lambda1=jnp.asarray(25.0))
    res = run_sweep(config, SPEC, gains={"BS": softer}, progress=False)
    ise, default = res["members"]["BS"]["ise"], chunked["ise"][:2]
    assert np.all(np.abs(ise[:, 6:] / default[:, 6:] - 1) > 1e-3)
    assert res["manifest"]["gains_sha256"]["BS"] != run_sweep(
        config, SPEC, max_chunks=0, progress=False)["manifest"]["gains_sha256"]["BS"]


def test_process_split_merges_to_the_same_sweep(tmp_path, chunked):
    config = SweepConfig(**{**CONFIG.__dict__, "chunk": 1, "members": 5})
    assert assigned_chunks(5, 1, 2) == [1, 3]
    out = tmp_path / "sweep"
    part = run_sweep(config, SPEC, out=out, process_index=1, process_count=2, progress=False)
    assert not part["complete"] and part["members"]["BS"]["indices"].tolist() == [1, 3]
    run_sweep(config, SPEC, out=out, resume=True, process_index=0, process_count=2,
              progress=False)
    merged = run_sweep(config, SPEC, out=out, resume=True, max_chunks=0, progress=False)
    assert merged["complete"]
    assert_members_close(merged["members"]["BS"], {k: v[:5] for k, v in chunked.items()})


def test_four_host_devices_give_the_one_device_results(tmp_path, batch8):
    """Seven members in chunks of 3 over 4 forced host devices (each chunk padded to 4)."""
    script = textwrap.dedent(f"""
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        assert len(jax.local_devices()) == 4, jax.local_devices()
        from jaxuvms.studies.sweep import SweepConfig, run_sweep
        from jaxuvms.studies.uncertainty import default_spec
        res = run_sweep(SweepConfig(controllers=("BS",), members=7, duration=0.3, chunk=3),
                        default_spec(seed=3), progress=False)
        assert res["timing"]["devices"] == 4 and res["timing"]["padded_chunk"] == 4
        np.savez({str(tmp_path / "four.npz")!r}, **res["members"]["BS"])
    """)
    env = {**os.environ, "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") +
                                       " --xla_force_host_platform_device_count=4").strip(),
           "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(tmp_path / "four.npz") as z:
        four = {k: z[k] for k in z.files}
    assert_members_close(four, {k: v[:7] for k, v in batch8.items()})


@pytest.mark.parametrize("changes, message", [
    ({"members": 0}, "^members:"),
    ({"controllers": ("XX",)}, "^controllers:"),
    ({"controllers": ()}, "^controllers:"),
    ({"duration": -1.0}, "^duration:"),
    ({"dt": 0.002}, r"^dt: must be in \(0, 0.001\] s \(the joint task's max_dt\)"),
    ({"chunk": 0}, "^chunk:"),
    ({"dtype": "float16"}, "^dtype:"),
    ({"first_index": 2**30}, "^first_index:"),
])
def test_config_names_the_bad_field(changes, message):
    with pytest.raises(ValueError, match=message):
        SweepConfig(**{**CONFIG.__dict__, **changes}).validate()


def test_cli_sweep_writes_the_report(tmp_path, batch8):
    from jaxuvms.cli import main
    from jaxuvms.studies.gains import save_gains

    gains = tmp_path / "gains.json"
    save_gains(gains, {"BS": BS.default_params(jnp.float64)}, {"note": "defaults"})
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(default_spec(seed=0).to_toml())  # --seed 3 overrides its seed
    out = tmp_path / "cli"
    argv = ["sweep", "--out", str(out), "--members", "8", "--controller", "BS",
            "--duration", "0.3", "--chunk", "8", "--spec", str(spec_file), "--seed", "3",
            "--gains", str(gains)]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    bs = summary["controllers"]["BS"]
    total = batch8["ise"].sum(axis=1)
    assert bs["ise_total"]["mean"] == pytest.approx(total.mean(), rel=1e-9)
    assert bs["ise_total"]["max"] == pytest.approx(total.max(), rel=1e-9)
    assert bs["worst_member"]["index"] == int(np.argmax(total))
    assert bs["failure"]["failures"] == 0 and bs["failure"]["wilson_95"][0] == 0.0
    rows = (out / "members.csv").read_text().splitlines()
    assert len(rows) == 9 and rows[0].startswith("controller,index,vehicle_mass")
    assert (out / "report.md").exists() and (out / "members_BS.npz").exists()
    assert main(argv) == 2  # the folder holds a sweep: refused without --resume
    assert main(argv + ["--resume"]) == 0  # nothing left to run: reads the chunks back


@pytest.mark.parametrize("argv, message", [
    (["--members", "0"], "members: must be"),
    (["--spec", "/nonexistent/spec.toml"], "No such file"),
    (["--controller", "XX"], "invalid choice"),
    (["--task", "force", "--controller", "TS"], "controllers: the force task takes"),
    (["--task", "triangle", "--dt", "0.005"], "dt: must be in (0, 0.002]"),
    (["--task", "plane"], "invalid choice"),
    (["--workers", "0"], "argument --workers: must be in [1, 64], got 0 (or 'auto')"),
    (["--workers", "many"], "must be an integer in [1, 64], got 'many' (or 'auto')"),
])
def test_cli_sweep_rejects_bad_arguments(tmp_path, argv, message):
    proc = subprocess.run([sys.executable, "-m", "jaxuvms", "sweep", "--out",
                           str(tmp_path / "x"), *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert not (tmp_path / "x").exists()  # refused before anything is written


@pytest.mark.slow
def test_float32_sweep_matches_float64(batch8):
    """Same draws (made in float64 on the host, then cast): float32 ISE within 1e-3 relative."""
    res = run_sweep(SweepConfig(**{**CONFIG.__dict__, "dtype": "float32"}), SPEC,
                    progress=False)["members"]["BS"]
    assert res["ise"].dtype == np.float32 and not res["diverged"].any()
    np.testing.assert_allclose(res["ise"].sum(1), batch8["ise"].sum(1), rtol=1e-3)


def test_cli_workers_auto_is_one_per_core_of_this_process_on_a_cpu(monkeypatch):
    """``--workers auto`` (the default): the cores of the process's affinity mask (a
    ``taskset`` or Slurm allocation, not the machine's count), capped at MAX_WORKERS, on the
    CPU backend; a number is taken as given."""
    import argparse

    from jaxuvms.cli import sweep as cli_sweep

    parser = argparse.ArgumentParser()
    cli_sweep.add_sweep_parser(parser.add_subparsers(dest="command"))
    assert parser.parse_args(["sweep"]).workers == "auto"
    assert parser.parse_args(["sweep", "--workers", "3"]).workers == 3
    monkeypatch.setattr(cli_sweep.os, "sched_getaffinity", lambda pid: {0, 5, 7}, raising=False)
    assert cli_sweep.resolved_workers("auto") == 3
    monkeypatch.setattr(cli_sweep.os, "sched_getaffinity", lambda pid: set(range(200)),
                        raising=False)
    assert cli_sweep.resolved_workers("auto") == 64
    assert cli_sweep.resolved_workers(2) == 2
