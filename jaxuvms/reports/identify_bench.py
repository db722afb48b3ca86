"""Report of ``jaxuvms identify bench`` (``jaxuvms.studies.identification.bench``):
``bench.toml`` (the fitted bench file, ``jaxuvms.dynamics.bench_io``: ``load_bench``, the
emulator's and ``hardware --emulate``'s ``--bench``), ``identify.json`` (each fitted number
with its start value, standard deviation and 95 % interval, the held ones, the residual RMS of
the start and the fitted model per channel, the held-out ISE predicted vs measured) and
``fit.png`` (measured vs fitted-model vs start-model positions per joint) when matplotlib
exists."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from jaxuvms.dynamics import bench_io
from jaxuvms.reports.figures import pyplot
from jaxuvms.studies.identification import bench
from jaxuvms.studies.run_store import atomic_write_text

UNITS = {field: unit.split(",")[0] for entries in bench_io.TABLES.values()
         for field, unit in entries}


def _num(x):
    """A finite float, or None (JSON has no infinity)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _rms(outputs: dict, log: bench.BenchLog, channels) -> dict:
    """Channel -> RMS over cycles 1..n-1 of (model - measured) / noise (stale rows left out)."""
    series = {"position": log.position, "velocity": log.velocity, "load": log.load}
    used = ~log.stale[1:]
    return {c: float(np.sqrt(np.mean(((outputs[c][1:] - series[c][1:]) / bench.noise_std(c))
                                     [used] ** 2))) for c in channels}


def summary(result: bench.BenchFit, log: bench.BenchLog, start, outputs: dict,
            held_out: bench.BenchLog | None = None, predicted_ise=None) -> dict:
    """The content of ``identify.json``; ``outputs`` maps ``(model, replay)`` (``start`` or
    ``fitted``, ``segments`` or ``whole``) to ``model_outputs``."""
    fitted = {}
    for name, entry in bench.fitted_values(result).items():
        field, joint = name.split("[")[0], int(name.split("[")[1][:-1]) - 1
        fitted[name] = {"value": entry["value"], "unit": UNITS[field],
                        "start": float(np.asarray(getattr(start, field))[joint]),
                        "std": _num(entry["std"]), "relative_std": _num(entry["relative_std"]),
                        "interval_95": [_num(v) for v in entry["interval"]],
                        "determined": entry["determined"]}
    held = {}
    for name in result.held:
        field, joint = name.split("[")[0], int(name.split("[")[1][:-1]) - 1
        held[name] = {"held_at": float(np.asarray(getattr(start, field))[joint]),
                      "unit": UNITS[field]}
    fit = result.fit
    doc = {
        "log": {"folder": log.source, "mode": log.mode, "rate_hz": log.rate_hz,
                "excitation": log.excitation,
                "duration_s": log.duration_s, "cycles": int(log.t.size)},
        "channels": list(result.channels),
        "noise_std": {c: bench.noise_std(c) for c in result.channels},
        "noise_definition": "one register unit's uniform rounding error, unit / sqrt(12), SI",
        "surrogate": "simulated position and speed compared unquantised; stale samples left out",
        "fitted": fitted,
        "held": held,
        "held_reason": f"relative std > {bench.MAX_RELATIVE_STD} (the log does not determine "
                       f"it): held at the start file's value, no interval",
        "residual_rms": {"start": result.start_rms, "fitted": fit.residual_rms,
                         "unit": "noise std"},
        "covariance": {"kind": fit.covariance_kind,
                       "segments": int(result.replay.q0.shape[0]),
                       "degrees_of_freedom": (fit.n_blocks - 1 if fit.n_blocks
                                              else fit.n_residuals - len(fit.names)),
                       "what": ("delete-one-segment jackknife, each deletion a Gauss-Newton "
                                "step from the solution" if fit.n_blocks else
                                "Gauss-Newton s^2 (J^T J)^-1 (one segment: no jackknife)")
                               + " (studies.identification.fit); a number is 'determined' "
                                 f"when its relative std is at most {bench.MAX_RELATIVE_STD}"},
        "model_error": {
            "flagged": bench.model_error(result), "threshold_rms": bench.MODEL_ERROR_RMS,
            "meaning": "the fitted residual RMS exceeds the threshold (noise std): the model "
                       "does not explain the log to its noise, and the intervals measure the "
                       "data's scatter, not the model's bias (module doc of "
                       "studies.identification.bench)"},
        "segment_cycles": result.segment_cycles,
        "tick_phase_s": result.tick_phase,
        "tick_phase_why": "the servo's 1 ms ticks end at tick_phase_s + k ms on the loop's "
                          "clock; a log does not record it, so the fit takes the phase whose "
                          "replay leaves the least residual (studies.identification.bench)",
        "residual_rms_by_channel": {
            f"{model}, {replay}": _rms(out, log, result.channels)
            for (model, replay), out in outputs.items()},
        "converged": fit.converged, "evaluations": fit.evaluations, "message": fit.message,
        "held_out": None,
    }
    if held_out is not None:
        predicted = np.asarray(predicted_ise, dtype=float)
        doc["held_out"] = {
            "folder": held_out.source, "mode": held_out.mode, "rate_hz": held_out.rate_hz,
            "excitation": held_out.excitation,
            "duration_s": held_out.duration_s,
            "ise_measured": held_out.ise.tolist(), "ise_predicted": predicted.tolist(),
            "ise_relative_error": (predicted / held_out.ise - 1.0).tolist(),
            "ise_unit": "rad^2 s (5.21)",
            "usb_latency_s": bench.usb_latency(held_out)}
    return doc


def figure(log: bench.BenchLog, start_outputs: dict, fitted_outputs: dict, path: Path):
    """Measured vs fitted-model vs start-model positions per joint, deg, the whole log's
    commands replayed from its start; False without matplotlib."""
    plt = pyplot()
    if plt is None:
        return False
    t = bench.read_times(log)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(t[:, j], np.degrees(log.position[:, j]), ".", ms=3, color="k",
                label="measured")
        ax.plot(t[:, j], np.degrees(fitted_outputs["position"][:, j]), "-", color="C0",
                label="fitted model")
        ax.plot(t[:, j], np.degrees(start_outputs["position"][:, j]), "--", color="C3",
                label="start model")
        ax.set_title(f"joint {j + 1}")
        ax.set_ylabel("position (deg)")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"identify bench: {log.mode} run at {log.rate_hz:g} Hz, its commands replayed "
                 f"from its start")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def write_identify_bench_report(result: bench.BenchFit, log: bench.BenchLog, start, out,
                                held_out: bench.BenchLog | None = None,
                                predicted_ise=None) -> list[Path]:
    """Write ``bench.toml``, ``identify.json`` and (with matplotlib) ``fit.png`` into ``out``;
    return the paths written."""
    out = Path(out)
    written = [bench_io.save_bench(result.params, out / "bench.toml")]
    outputs = {(model, replay): bench.model_outputs(params, log, cycles, result.tick_phase)
               for model, params in (("start", start), ("fitted", result.params))
               for replay, cycles in (("segments", result.segment_cycles), ("whole", None))}
    doc = summary(result, log, start, outputs, held_out, predicted_ise)
    atomic_write_text(out / "identify.json", json.dumps(doc, indent=2) + "\n")
    written.append(out / "identify.json")
    if figure(log, outputs["start", "whole"], outputs["fitted", "whole"], out / "fit.png"):
        written.append(out / "fit.png")
    return written
