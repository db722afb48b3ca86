"""Bench identification (jaxuvms.studies.identification.bench) against logs recorded by the real
hardware loop (``hardware.loop.run_loop``) on the emulated arm (``hardware.arm_plant`` behind
the virtual AX-12A bus, virtual clock: deterministic) with known, non-default parameters.

Oracles: the emulator itself (the replay of a log's commands at the true parameters reproduces
its measurements to the quantisation noise, the seed's do not). The log reader and ``identify
bench`` refuse bad input naming it (default suite, on a log written in the loop's format);
the tests that run the emulated loop (the replay, the CLI round trip with every default field
fitted) are marked slow: the emulated arm's and the replay's compilations take tens of
seconds on two cores. The recovery at a small size (a synthetic steps log made by the fit's
own replay program, fitted back) runs by default: one compilation.
"""

import argparse
import importlib.util
import json

import numpy as np
import pytest

from jaxuvms.argtypes import UsageError
from jaxuvms.cli.identify import add_identify_parser
from jaxuvms.control.bench import bench_reference
from jaxuvms.dynamics import bench_arm, bench_io
from jaxuvms.hardware.loop import LoopConfig, csv_columns
from jaxuvms.studies.identification import bench as ib

RATE_HZ = 16.0
SEED = bench_arm.seed_bench()
TRUE = bench_arm.updated(
    SEED, static_friction=np.asarray(SEED.static_friction) * 1.3,
    viscous_friction=(0.02, 0.03, 0.02, 0.01), compliance_slope=(64.0,) * 4,
    rotor_inertia=(2e-4,) * 4, link_mass=np.asarray(SEED.link_mass) * 1.2)


def record(folder, mode, duration_s, params=TRUE, excitation="trajectory"):
    """A log of the hardware loop on the emulated arm with ``params`` (1 ms USB latency)."""
    config = LoopConfig(mode=mode, rate_hz=RATE_HZ, duration_s=duration_s,
                        excitation=excitation)
    ib.run_emulated(params, bench_reference(0, RATE_HZ).position, config, folder, 1e-3)
    return folder


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The training log: the open loop on the steps excitation, 6 s; the held-out one: the PID
    compensator on the Chapter 5 trajectory, 3 s (another controller and reference)."""
    root = tmp_path_factory.mktemp("bench_logs")
    return {"train": record(root / "train", "open", 6.0, excitation="steps"),
            "held_out": record(root / "held_out", "pid", 3.0)}


def _value(params, name):
    field, joint = name.split("[")[0], int(name.split("[")[1][:-1]) - 1
    return float(np.asarray(getattr(params, field))[joint])


def identify(argv):
    parser = argparse.ArgumentParser()
    add_identify_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["identify", "bench", *argv])
    return args.func(args)


# -- the replay --------------------------------------------------------------------------------

@pytest.mark.slow
def test_replay_at_the_true_parameters_reproduces_the_log(logs):
    """The logged commands replayed at the log's timing through the true model, at the best of
    ``TICK_PHASES``, give back the measured positions and speeds to about their quantisation
    noise on both logs (the replay and the emulator share ``bench_step`` and its friction; RMS
    in noise units: position below 1.5, speed below 2, the rest of the speed's being the
    segments' rounded starts); the seed model misses the positions by several times more."""
    for name in ("train", "held_out"):
        log = ib.read_log(logs[name])
        rms = {}
        for label, params in (("true", TRUE), ("seed", SEED)):
            per_phase = []
            for phase in ib.TICK_PHASES:
                out = ib.model_outputs(params, log, ib.SEGMENT_CYCLES, phase)
                per_phase.append({c: float(np.sqrt(np.mean(
                    ((out[c] - getattr(log, c)) / ib.noise_std(c))[1:] ** 2)))
                    for c in ("position", "velocity")})
            rms[label] = min(per_phase, key=lambda r: r["position"] ** 2 + r["velocity"] ** 2)
        print(name, rms)
        assert rms["true"]["position"] < 1.5 and rms["true"]["velocity"] < 2.0, (name, rms)
        assert rms["seed"]["position"] > 3 * rms["true"]["position"], (name, rms)


@pytest.mark.slow
def test_segments_cover_every_cycle_once(logs):
    log = ib.read_log(logs["train"])
    replay = ib.make_replay(log, ("position",), 5)
    cycles = np.asarray(replay.cycle)
    assert sorted(cycles[cycles >= 0].tolist()) == list(range(1, log.t.size))
    assert np.all(np.asarray(replay.weight)[0][cycles < 0] == 0)
    # Each segment starts from its first cycle's measurement.
    np.testing.assert_array_equal(np.asarray(replay.q0), log.position[0:log.t.size - 1:5])


FIELDS = ("static_friction", "compliance_slope")


@pytest.fixture(scope="module")
def short_log():
    """1.5 s of the steps excitation replayed through ``TRUE`` (``ib.synthetic_log``: one
    segment from the start, rounded to the registers), by the program the fit of ``FIELDS``
    compiles: the module's one compilation of the replay."""
    return ib.synthetic_log(TRUE, 1.5, FIELDS)


def test_synthetic_log_is_the_open_loop_on_steps_rounded_to_the_registers(short_log):
    """The synthetic log has the emulated loop's timing (its cycle reads as 1.02 ms of USB
    latency, near the 1 ms of ``record``'s logs), and measurements on the registers' grid
    that move (the arm follows the steps)."""
    log = short_log
    assert log.t.size == 24 and log.mode == "open" and log.excitation == "steps"
    assert ib.usb_latency(log) == pytest.approx(1.02e-3, abs=1e-5)
    counts = log.position / bench_arm.RAD_PER_COUNT
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.ptp(log.position, axis=0).min() > 0.1  # rad: every joint moved
    with pytest.raises(ValueError, match="seconds: must give at least 8 cycles"):
        ib.synthetic_log(TRUE, 0.25, FIELDS)


def test_fit_recovers_friction_and_compliance_from_a_short_steps_log(short_log):
    """Recovery at a small size (issue 20: in the default suite): 1.5 s of steps replayed
    through a known model (``TRUE``: static friction 1.3x the seed's, compliance slope 64,
    viscous friction, rotor inertia and link masses non-default) from its start, rounded to
    the registers, and fitted the same way (one segment: the data's only error is the
    rounding); static friction and compliance slope fitted from the seed's (23 % and 50 %
    off, the rest known) come back within 5 % (measured: 1.7 %) and the fit ends near the
    rounding noise (RMS < 2 noise std; measured 1.03). (Cut into the default 8-cycle
    segments, which start from the rounded measurements, the same fit leaves RMS 4.0 and
    static friction 2 at +21 %: with exact stick-slip a start half a count off can decide
    whether a joint breaks away.) One compilation of the replay and its Jacobian (the
    fixture's; ``fit.compiled``) serves the log and the fit; the fit stops at 12 evaluations
    (SciPy's tolerances are not met on rounded data). Measured with the fixture: 26.3 s
    (23.6 s making the log, nearly all XLA compile; 2.7 s the fit) and, in a second run,
    37.0 s (33.5 + 3.5), ``taskset -c 1 pytest tests/identify/test_identify_bench.py
    --durations=6`` on the AMD EPYC Zen 3 (AVX2 + FMA, 2 cores), load 1.9-2.0 (the other
    core busy with another job)."""
    start = bench_arm.updated(TRUE, static_friction=SEED.static_friction,
                              compliance_slope=SEED.compliance_slope)
    result = ib.fit_bench(short_log, start, FIELDS, segment_cycles=None, max_evaluations=12,
                          tick_phase=0.0, log_progress=False)
    assert result.held == () and result.fit.residual_rms < 2.0 < result.start_rms
    errors = {name: entry["value"] / _value(TRUE, name) - 1.0
              for name, entry in ib.fitted_values(result).items()}
    assert max(abs(e) for e in errors.values()) < 0.05, errors


# -- the log reader --------------------------------------------------------------------------

@pytest.fixture
def log_copy(tmp_path):
    """A log in the loop's format (``csv_columns``, the summary's entries) with arbitrary
    finite numbers: what the reader checks, without running the loop."""
    folder = tmp_path / "log"
    folder.mkdir()
    header = csv_columns(True)
    rng = np.random.default_rng(3)
    rows = rng.uniform(0.0, 1.0, (12, len(header)))
    rows[:, header.index("t_s")] = np.arange(12) / RATE_HZ
    (folder / "samples.csv").write_text(
        ",".join(header) + "\n" + "\n".join(",".join(str(float(x)) for x in r) for r in rows) + "\n")
    summary = {"config": {"mode": "pid", "rate_hz": RATE_HZ, "duration_s": 0.75,
                          "read_load": True},
               "servos": {"initial_positions": [512] * 4, "moving_speed": [0] * 4,
                          "return_delay_time": [250] * 4},
               "ise": [0.0] * 4}
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def test_reader_takes_the_loop_format(log_copy):
    log = ib.read_log(log_copy)
    assert log.t.size == 12 and log.position.shape == (12, 4) and log.mode == "pid"


def test_segment_blocks_follow_the_residual_order(log_copy):
    """Each residual's block is the segment of the cycle it compares ((cycle - 1) // L: the
    segments cut the log in order), in ``residual_function``'s (channels, S, L, 4) order."""
    replay = ib.make_replay(ib.read_log(log_copy), ("position", "velocity"), 4)
    cycle = np.broadcast_to(np.asarray(replay.cycle)[None, :, :, None],
                            replay.measured.shape).ravel()
    blocks = ib.segment_blocks(replay)
    used = cycle >= 0
    np.testing.assert_array_equal(blocks[used], (cycle[used] - 1) // 4)
    assert np.unique(blocks).size == 3


def test_the_tick_phase_moves_the_ticks_not_the_shapes(log_copy):
    """A replay at another tick phase has the same array shapes (the fit tries phases on one
    compiled program) and its samples and commands shifted by at most one tick; a phase
    outside [0, 1 ms) is refused by name."""
    log = ib.read_log(log_copy)
    at = {phase: ib.make_replay(log, ("position",), 4, tick_phase=phase)
          for phase in ib.TICK_PHASES}
    base = at[0.0]
    for phase, replay in at.items():
        assert all(np.shape(a) == np.shape(b) for a, b in zip(replay, base)), phase
        shift = np.asarray(replay.sample_tick) - np.asarray(base.sample_tick)
        assert np.all(np.abs(shift) <= 1), phase
    assert any(not np.array_equal(r.sample_tick, base.sample_tick) for r in at.values())
    with pytest.raises(ValueError, match="tick_phase: must be in"):
        ib.make_replay(log, ("position",), 4, tick_phase=1e-3)


def _edit_csv(folder, edit):
    path = folder / "samples.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")


def test_reader_refuses_a_missing_column(log_copy):
    def drop(lines):
        rows = [line.split(",") for line in lines]
        i = rows[0].index("goal_counts_3")
        return [",".join(r[:i] + r[i + 1:]) for r in rows]

    _edit_csv(log_copy, drop)
    with pytest.raises(ib.LogError, match="column goal_counts_3: missing"):
        ib.read_log(log_copy)


def test_reader_refuses_a_non_finite_entry(log_copy):
    def spoil(lines):
        rows = [line.split(",") for line in lines]
        rows[4][rows[0].index("pos_2")] = "nan"
        return [",".join(r) for r in rows]

    _edit_csv(log_copy, spoil)
    with pytest.raises(ib.LogError, match="column pos_2: not finite in row 4"):
        ib.read_log(log_copy)


def test_reader_takes_the_excitation_and_refuses_an_unknown_one(log_copy):
    """A log written before ``--excitation`` existed followed the trajectory; the held-out
    check reruns the log's own reference, so an unknown one is refused by name."""
    assert ib.read_log(log_copy).excitation == "trajectory"
    summary = json.loads((log_copy / "summary.json").read_text())
    summary["config"]["excitation"] = "steps"
    (log_copy / "summary.json").write_text(json.dumps(summary))
    assert ib.read_log(log_copy).excitation == "steps"
    summary["config"]["excitation"] = "chirp"
    (log_copy / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ib.LogError, match="config.excitation: 'chirp' is unknown"):
        ib.read_log(log_copy)


def test_reader_refuses_a_short_log_and_a_missing_summary_entry(log_copy):
    text = (log_copy / "summary.json").read_text()
    summary = json.loads(text)
    del summary["servos"]["moving_speed"]
    (log_copy / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ib.LogError, match="servos.moving_speed: missing"):
        ib.read_log(log_copy)
    (log_copy / "summary.json").write_text(text)
    _edit_csv(log_copy, lambda lines: lines[:ib.MIN_CYCLES])
    with pytest.raises(ib.LogError, match=f"{ib.MIN_CYCLES - 1} cycles; need at least"):
        ib.read_log(log_copy)
    (log_copy / "summary.json").unlink()
    with pytest.raises(ib.LogError, match="summary.json: missing"):
        ib.read_log(log_copy)


# -- the command line ------------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["--fit", "stiction"], "--fit: unknown or repeated parameter 'stiction'"),
    (["--channels", "current"], "--channels: unknown or repeated channel 'current'"),
    (["--start", "none.toml"], "--start: no bench file"),
])
def test_cli_refuses_bad_options(log_copy, tmp_path, argv, message):
    with pytest.raises(UsageError, match=message):
        identify(["--log", str(log_copy), "--out", str(tmp_path / "o"), *argv])


def test_cli_refuses_a_bad_log_by_name(tmp_path):
    with pytest.raises(UsageError, match=r"--log .*samples.csv: missing"):
        identify(["--log", str(tmp_path), "--out", str(tmp_path / "o")])


def test_cli_usage_error_exits_2_with_one_line(tmp_path, capsys):
    from jaxuvms.cli import main

    assert main(["identify", "bench", "--log", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "samples.csv: missing" in err[0]


# -- the round trip (slow) --------------------------------------------------------------------

@pytest.mark.slow
def test_cli_round_trip_recovers_the_truth_and_predicts_the_held_out_ise(logs, tmp_path):
    """Issue 20 item 2's proof. Every default field fitted from the seed through ``identify
    bench`` on the 6 s steps log of the emulated arm with the known, non-default ``TRUE``:
    the static and viscous friction, compliance slope of every joint and the masses of links
    2-4 within 6 % of the truth (measured: 4.9 %); link 1's mass (on joint 1's vertical axis:
    it moves nothing) held without an interval; every rotor inertia the log determines within
    25 % (measured: rotors 1 and 4, +18 % and -2 %; rotors 2 and 3 not determined, relative std
    ~0.4); the fitted ``bench.toml`` loads and holds the reported numbers, each inside its
    interval; no model error (residual RMS below 1.5 noise std: the emulator and the fit
    share the friction step; measured 1.31) and the jackknife's 95 % intervals cover at least
    15 of the 19 truths (measured 17); run in the held-out PID loop on the Chapter 5
    trajectory it predicts that run's ISE per joint within 5 % (measured: within 0.9 %)."""
    out = tmp_path / "out"
    assert identify(["--log", str(logs["train"]), "--held-out", str(logs["held_out"]),
                     "--out", str(out)]) == 0
    doc = json.loads((out / "identify.json").read_text())
    assert set(doc["held"]) == {"link_mass[1]"}, doc["held"]
    assert set(doc["fitted"]) == {f"{f}[{j}]" for f in ib.DEFAULT_FIT
                                  for j in (1, 2, 3, 4)} - {"link_mass[1]"}
    assert doc["residual_rms"]["fitted"] < doc["residual_rms"]["start"] / 5
    assert not doc["model_error"]["flagged"] and doc["covariance"]["segments"] == 12
    fitted = bench_io.load_bench(out / "bench.toml")
    errors, rotor, covered = {}, {}, 0
    for name, entry in doc["fitted"].items():
        assert _value(fitted, name) == entry["value"]
        low, high = entry["interval_95"]
        assert low < entry["value"] < high
        covered += low <= _value(TRUE, name) <= high
        error = entry["value"] / _value(TRUE, name) - 1.0
        if not name.startswith("rotor_inertia"):
            errors[name] = error
        elif entry["determined"]:
            rotor[name] = error
    print(f"covered {covered}; rotor {rotor}; others {errors}")
    assert covered >= 15, covered
    assert len(errors) == 15 and max(abs(e) for e in errors.values()) < 0.06, errors
    assert len(rotor) >= 2 and max(abs(e) for e in rotor.values()) < 0.25, rotor
    for name, entry in doc["held"].items():
        assert _value(fitted, name) == entry["held_at"]
    ratio = np.asarray(doc["held_out"]["ise_predicted"]) / np.asarray(
        doc["held_out"]["ise_measured"])
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio
    assert (out / "fit.png").is_file() == (importlib.util.find_spec("matplotlib") is not None)
