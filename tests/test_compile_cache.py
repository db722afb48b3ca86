"""The CLI's persistent compilation cache: where it goes, how it is switched off, that it hits."""

import os
import subprocess
import sys
import textwrap

import pytest

from jaxuvms import cli
from jaxuvms.cli import compile_cache
from jaxuvms.cli import simulate as simulate_command


def test_folder_from_option_then_environment_then_default(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXUVMS_COMPILE_CACHE", str(tmp_path / "env"))
    assert compile_cache.resolve(str(tmp_path / "opt")) == tmp_path / "opt"
    assert compile_cache.resolve(None) == tmp_path / "env"
    monkeypatch.delenv("JAXUVMS_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.resolve(None) == tmp_path / "xdg" / "jaxuvms" / "xla"


@pytest.mark.parametrize("off", ["off", "OFF", "0", "none", ""])
def test_switched_off_by_option_or_environment(monkeypatch, off):
    assert compile_cache.resolve(off) is None
    monkeypatch.setenv("JAXUVMS_COMPILE_CACHE", off)
    assert compile_cache.resolve(None) is None


def test_an_unusable_folder_leaves_the_cache_off_with_a_warning(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert compile_cache.enable(blocker / "xla") is None
    assert "compilation cache off" in capsys.readouterr().err


def test_the_command_line_enables_the_folder_it_is_given(monkeypatch, tmp_path):
    seen = []
    monkeypatch.setattr(compile_cache, "enable", seen.append)
    monkeypatch.setattr(simulate_command, "cmd_simulate", lambda args: 0)
    assert cli.main(["--compile-cache", str(tmp_path / "c"), "simulate"]) == 0
    assert cli.main(["--compile-cache", "off", "simulate"]) == 0
    assert seen == [tmp_path / "c", None]


def _options(parser):
    """Every option string of ``parser`` and of its subcommands' parsers."""
    for action in parser._actions:
        yield from action.option_strings
        if isinstance(action.choices, dict):  # the subcommands: name -> parser
            for sub in action.choices.values():
                yield from _options(sub)


def test_no_command_line_option_enters_jax_cache_keys():
    """JAX adds every ``sys.argv`` entry that starts with ``--xla`` to its cache keys
    (``jax._src.cache_key``): such an option would make a command miss the entries the same
    command wrote without it."""
    options = set(_options(cli.build_parser()))
    assert "--loops" in options and "--out" in options  # subcommands' options are read too
    assert not [o for o in options if o.startswith("--xla")]


def test_a_second_process_loads_the_compiled_program_from_the_cache(tmp_path):
    script = textwrap.dedent("""
        import logging, sys
        from pathlib import Path
        logging.basicConfig(level=logging.DEBUG, stream=sys.stdout, format="%(message)s")
        from jaxuvms.cli import compile_cache
        compile_cache.enable(Path(sys.argv[1]))
        import jax, jax.numpy as jnp
        from jaxuvms import dynamics as dyn
        p = dyn.seed_uvms()
        print(jax.jit(dyn.mass_matrix)(p, jnp.zeros(9)).sum())
    """)
    env = {k: v for k, v in os.environ.items() if k != "JAXUVMS_COMPILE_CACHE"}
    run = [sys.executable, "-c", script, str(tmp_path / "cache")]
    first = subprocess.run(run, capture_output=True, text=True, env=env, timeout=120, check=True)
    entries = sorted(p.name for p in (tmp_path / "cache").glob("jit_mass_matrix-*"))
    second = subprocess.run(run, capture_output=True, text=True, env=env, timeout=120, check=True)
    assert "cache hit for 'jit_mass_matrix'" not in first.stdout
    assert len(entries) == 1
    assert "Persistent compilation cache hit for 'jit_mass_matrix'" in second.stdout
    assert sorted(p.name for p in (tmp_path / "cache").glob("jit_mass_matrix-*")) == entries
    assert first.stdout.splitlines()[-1] == second.stdout.splitlines()[-1]
