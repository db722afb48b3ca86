"""The commands' XLA:CPU option (each rollout's loop as one kernel, their default): how it is
merged into ``XLA_FLAGS``, when the command line sets it (before JAX starts), that XLA applies
it to a closed loop, compiles it in bounded memory and computes the same numbers."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from jaxuvms import cli
from jaxuvms.cli import simulate as simulate_command
from jaxuvms.cli import xla_cpu

ENTRIES = f"{xla_cpu.OPTION}={xla_cpu.THRESHOLD},{xla_cpu.SCHEDULER}=false"
ONE_KERNEL = f"--xla_backend_extra_options={ENTRIES}"


@pytest.mark.parametrize("given, expected", [
    ("", ONE_KERNEL),
    ("--xla_dump_to=/tmp/d", f"--xla_dump_to=/tmp/d {ONE_KERNEL}"),
    ("--xla_backend_extra_options=xla_cpu_a=1",
     f"--xla_backend_extra_options=xla_cpu_a=1,{ENTRIES}"),
    # XLA reads the last --xla_backend_extra_options only: the entries go there
    ("--xla_backend_extra_options=a=1 --xla_backend_extra_options=b=2 --x=1",
     f"--xla_backend_extra_options=a=1 --xla_backend_extra_options=b=2,{ENTRIES} --x=1"),
    # the user's own settings are kept, each on its own
    (f"--xla_backend_extra_options=b=2,{xla_cpu.OPTION}=1024",
     f"--xla_backend_extra_options=b=2,{xla_cpu.OPTION}=1024,{xla_cpu.SCHEDULER}=false"),
    (f"--xla_backend_extra_options={xla_cpu.SCHEDULER}=true,{xla_cpu.OPTION}=1024",
     f"--xla_backend_extra_options={xla_cpu.SCHEDULER}=true,{xla_cpu.OPTION}=1024"),
])
def test_the_option_is_merged_into_the_flags_given(given, expected):
    assert xla_cpu.with_small_loops(given) == expected


def test_enable_sets_the_environment():
    environ = {"XLA_FLAGS": "--xla_dump_to=/tmp/d"}
    assert xla_cpu.enable(environ) == environ["XLA_FLAGS"] == f"--xla_dump_to=/tmp/d {ONE_KERNEL}"
    environ = {}
    assert xla_cpu.enable(environ) == environ["XLA_FLAGS"] == ONE_KERNEL


def test_the_command_line_sets_it_unless_told_otherwise(monkeypatch):
    seen = []
    monkeypatch.setattr(xla_cpu, "enable", lambda: seen.append("enable"))
    monkeypatch.setattr(simulate_command, "cmd_simulate", lambda args: 0)
    monkeypatch.delenv(xla_cpu.ENV)  # conftest sets xla-default for the suite
    assert cli.main(["simulate"]) == 0
    assert cli.main(["--loops", "one-kernel", "simulate"]) == 0
    assert seen == ["enable", "enable"]
    assert cli.main(["--loops", "xla-default", "simulate"]) == 0
    monkeypatch.setenv(xla_cpu.ENV, "xla-default")
    assert cli.main(["simulate"]) == 0
    assert seen == ["enable", "enable"]
    assert cli.main(["--loops", "one-kernel", "simulate"]) == 0  # the option wins
    assert seen == ["enable", "enable", "enable"]


def test_a_bad_environment_value_is_a_usage_error_naming_the_choices(monkeypatch, capsys):
    monkeypatch.setenv(xla_cpu.ENV, "fast")
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert xla_cpu.ENV in err and "one-kernel, xla-default" in err and "'fast'" in err


def test_the_command_line_sets_it_before_jax_starts_its_backend():
    script = textwrap.dedent("""
        import jax, jax.numpy as jnp
        from jaxuvms import cli
        from jaxuvms.cli import simulate

        def probe(args):
            f = lambda x: jax.lax.scan(lambda c, _: (jnp.sin(c) * 2 + c, None), x, None,
                                       length=10)[0]
            text = jax.jit(f).lower(jnp.ones(4096)).compile().as_text()
            print("one kernel" if "xla_cpu_small_call" in text else "thunks")
            return 0

        simulate.cmd_simulate = probe
        cli.main(["simulate"])
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", xla_cpu.ENV)}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300, check=True)
    assert out.stdout.split()[-2:] == ["one", "kernel"]


# "DL": DL's closed loop, the models closed over. "BS-gains": BS's closed loop over four gain
# sets, the models as arguments: with the loop one kernel and LLVM's machine scheduler on,
# XLA's compile of this program grew past 22 GB.
_CLOSED_LOOP = textwrap.dedent("""
    import json, sys, jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    from jaxuvms.control import BS, DL, closed_loop, joint_task_initial_zeta, nominal_model
    from jaxuvms.control import scenario_plant
    from jaxuvms.dynamics import State
    plant = scenario_plant()
    state0 = State(joint_task_initial_zeta(), jnp.zeros(9))
    if sys.argv[1] == "DL":
        run = jax.jit(lambda g: closed_loop(DL, g, nominal_model(plant), plant, state0, 100))
        args = (DL.default_params(),)
    else:
        gains = jax.vmap(lambda s: BS.default_params().replace(
            lambda2=BS.default_params().lambda2 * s))(jnp.asarray([1.0, 0.8, 100.0, 1.2]))
        loop = lambda g, nominal, plant: closed_loop(BS, g, nominal, plant, state0, 300,
                                                     decimation=10)
        run = jax.jit(jax.vmap(loop, in_axes=(0, None, None)))
        args = (gains, nominal_model(plant), plant)
    compiled = run.lower(*args).compile()
    res = compiled(*args)
    print(json.dumps({"one_kernel": "xla_cpu_small_call" in compiled.as_text(),
                      "diverged": [bool(d) for d in jnp.atleast_1d(res.diverged)],
                      "ise": [[float(x) for x in m] for m in jnp.atleast_2d(res.metrics.ise)]}))
""")
MEMORY_LIMIT = 8 << 30  # bytes of address space for the process that compiles it
STABLE = {"DL": (0,), "BS-gains": (0, 1, 3)}  # BS-gains: lambda2 x 100 diverges


def _limit_memory():
    import resource
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def _run(program, xla_flags):
    env = dict(os.environ, XLA_FLAGS=xla_flags)
    out = subprocess.run([sys.executable, "-c", _CLOSED_LOOP, program], env=env,
                         capture_output=True, text=True, timeout=600, check=True,
                         preexec_fn=_limit_memory)
    return json.loads(out.stdout.splitlines()[-1])


@pytest.mark.parametrize("program", sorted(STABLE))
def test_xla_compiles_the_closed_loop_as_one_kernel_in_bounded_memory_and_the_same(program):
    one = _run(program, xla_cpu.with_small_loops(""))
    # 0 switches XLA's pass off: every fused kernel called on its own, as for a large loop
    default = _run(program, f"--xla_backend_extra_options={xla_cpu.OPTION}=0")
    assert one["one_kernel"] and not default["one_kernel"]
    assert one["diverged"] == default["diverged"]
    assert [k for k, d in enumerate(one["diverged"]) if not d] == list(STABLE[program])
    for k in STABLE[program]:  # the members that stay stable: equal errors
        assert one["ise"][k] == pytest.approx(default["ise"][k], rel=1e-12, abs=0)
        assert all(x > 0 for x in one["ise"][k][6:])


def test_the_main_job_runs_one_kernel_by_default(tmp_path):
    """``jaxuvms reproduce`` (BS, 0.5 s) with neither the option nor the variable: its manifest
    records the flags it ran under, its summary a run that tracked."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", xla_cpu.ENV)}
    subprocess.run([sys.executable, "-m", "jaxuvms", "reproduce", "--duration", "0.5",
                    "--controllers", "BS", "--no-bench", "--no-tasks", "--out", str(tmp_path)],
                   env=env, capture_output=True, text=True, timeout=600, check=True)
    info = json.loads((tmp_path / "manifest.json").read_text())["info"]
    assert info["xla_flags"] == xla_cpu.with_small_loops("")
    runs = json.loads((tmp_path / "summary.json").read_text())["runs"]
    assert {run["controller"] for run in runs} == {"BS"}
    for run in runs:  # the default mismatch and the matched plant
        assert not run["diverged"]
        assert all(0 < v < 1e-3 for v in run["metrics"]["ise"].values()), run["metrics"]["ise"]
