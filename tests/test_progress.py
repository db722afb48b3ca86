"""The one progress mechanism (jaxuvms.studies.progress): log lines, a tqdm bar, nothing; the
mode from --progress or $JAXUVMS_PROGRESS, a bad one refused by name."""

import io

import pytest

from jaxuvms.cli import main
from jaxuvms.studies import progress


@pytest.fixture(autouse=True)
def _no_mode(monkeypatch):
    monkeypatch.delenv(progress.ENV, raising=False)
    yield
    progress.set_mode(None)


def test_log_lines_count_and_estimate_what_is_left():
    progress.set_mode("log")
    out = io.StringIO()
    bar = progress.Phase("sweep DL", total=4, unit="chunks", stream=out)
    with bar:
        bar.update(info="0 diverged")
        bar.update(2)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("sweep DL: 1/4 chunks, ") and "ETA" in lines[0]
    assert lines[0].endswith(", 0 diverged")
    assert lines[1].startswith("sweep DL: 3/4 chunks, ")


def test_a_resumed_phase_says_so_and_estimates_from_its_own_steps_only():
    progress.set_mode("log")
    out = io.StringIO()
    progress.Phase("reproduce", total=8, unit="stages", initial=7, stream=out)
    assert out.getvalue() == "reproduce: 7/8 stages done before (resumed)\n"
    bar = progress.Phase("tune NN adam", total=10, initial=8, enabled=False)
    assert bar.eta() is None  # nothing run yet in this process: no rate to go by
    bar.start -= 2.0  # two seconds for the one step below
    bar.update()
    assert bar.done == 9
    assert bar.eta() == pytest.approx(2.0, rel=0.05)  # one step left at 2 s each


def test_a_compilation_reports_its_seconds():
    progress.set_mode("log")
    out = io.StringIO()
    with progress.Phase("sweep DL", stream=out, busy=("compiling", "compiled in")):
        pass
    with progress.Phase("simulate ensemble", stream=out, busy=("running 8 members", "ran in")):
        pass
    lines = out.getvalue().splitlines()
    assert lines[0] == "sweep DL: compiling"
    assert lines[1].startswith("sweep DL: compiled in ") and lines[1].endswith(" s")
    assert lines[2:3] == ["simulate ensemble: running 8 members"]
    assert lines[3].startswith("simulate ensemble: ran in ")


def test_off_and_disabled_print_nothing():
    out = io.StringIO()
    progress.set_mode("off")
    with progress.Phase("x", total=2, stream=out) as bar:
        bar.update()
    progress.note("a note", stream=out)
    progress.set_mode("log")
    with progress.Phase("x", total=2, stream=out, enabled=False) as bar:
        bar.update()
    assert out.getvalue() == ""


def test_the_bar_draws_with_tqdm_and_notes_keep_it_intact():
    pytest.importorskip("tqdm")
    progress.set_mode("bar")
    out = io.StringIO()
    with progress.Phase("tune NN adam", total=3, unit="iterations", stream=out) as bar:
        bar.update(info="loss 0.5")
        progress.note("measured", stream=out)
    text = out.getvalue()
    assert "tune NN adam" in text and "1/3" in text and "loss 0.5" in text
    assert "measured" in text
    with progress.Phase("sweep DL", stream=out, busy=("compiling", "compiled in")):
        pass
    assert "sweep DL: compiled in" in out.getvalue()


def test_auto_is_log_lines_off_a_terminal():
    assert progress.resolved_mode(io.StringIO()) == "log"


@pytest.mark.parametrize("mode", ["loud", "LOG"])
def test_a_bad_mode_is_refused_naming_the_choices(mode):
    with pytest.raises(ValueError, match="progress: must be one of auto, bar, log, off"):
        progress.set_mode(mode)


def test_a_bad_environment_value_is_refused_before_any_work(monkeypatch, capsys):
    monkeypatch.setenv(progress.ENV, "loud")
    with pytest.raises(SystemExit) as exc:
        main(["--compile-cache", "off", "simulate", "--out", "/proc/x"])  # refused first
    assert exc.value.code == 2
    assert "JAXUVMS_PROGRESS: must be one of auto, bar, log, off, got 'loud'" in \
        capsys.readouterr().err
