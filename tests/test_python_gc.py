"""The commands trace with Python's collector relaxed (jaxuvms.cli.python_gc)."""

import gc

import pytest

from jaxuvms import cli
from jaxuvms.cli import python_gc
from jaxuvms.cli import simulate as simulate_command


def test_relaxed_sets_the_thresholds_inside_and_restores_them_after_an_error():
    before = gc.get_threshold()
    with pytest.raises(RuntimeError):
        with python_gc.relaxed((5000, 7, 3)):
            assert gc.get_threshold() == (5000, 7, 3)
            raise RuntimeError("inside")
    assert gc.get_threshold() == before


def test_a_command_runs_with_the_relaxed_thresholds_and_leaves_them_as_they_were(monkeypatch):
    seen = []
    monkeypatch.setattr(simulate_command, "cmd_simulate",
                        lambda args: seen.append(gc.get_threshold()) or 0)
    with python_gc.relaxed((700, 10, 10)):  # CPython's defaults, whatever ran before
        assert cli.main(["simulate"]) == 0
        assert seen == [python_gc.THRESHOLDS]
        assert gc.get_threshold() == (700, 10, 10)
