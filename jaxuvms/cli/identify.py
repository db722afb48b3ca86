"""``jaxuvms identify``: models fitted to logs. ``identify bench``: the bench arm's friction,
compliance, rotor inertia and link masses fitted to a ``jaxuvms hardware`` log (best one run
with ``--excitation steps``)
(``jaxuvms.studies.identification.bench``), reported by ``jaxuvms.reports.identify_bench``
(``OUT/bench.toml``, ``OUT/identify.json``, ``OUT/fit.png``); ``identify vehicle``: the
vehicle's added mass, damping and current fitted to a logged trajectory
(``jaxuvms.cli.identify_vehicle``)."""

from __future__ import annotations

import argparse

from jaxuvms.argtypes import UsageError, number, writable_folder

EVALUATIONS_MAX = 10_000


def add_identify_parser(sub):
    """Register ``identify`` and its ``bench`` kind; returns the kinds' subparsers (``kinds``)
    for the other kinds to register on."""
    p = sub.add_parser("identify", help="fit a model to logs: the bench arm (bench) or the "
                                        "vehicle (vehicle)")
    from jaxuvms.cli.identify_vehicle import add_vehicle_parser

    kinds = p.add_subparsers(dest="kind", required=True, metavar="KIND")
    add_bench_parser(kinds)
    add_vehicle_parser(kinds)
    return kinds


def add_bench_parser(kinds):
    """Register ``bench`` on the subparsers of ``jaxuvms identify``."""
    from jaxuvms.studies.identification import bench

    b = kinds.add_parser("bench", help="fit the bench arm's uncertain numbers to a `jaxuvms "
                         "hardware` log (real or emulated)",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    b.add_argument("--log", metavar="DIR", required=True,
                   help="folder of a `jaxuvms hardware` run (samples.csv, summary.json)")
    b.add_argument("--held-out", metavar="DIR", default=None,
                   help="folder of a second run whose ISE the fitted model predicts (its loop "
                        "run on the emulated arm with the fitted numbers)")
    b.add_argument("--start", metavar="FILE", default=None,
                   help="bench file (jaxuvms.dynamics.bench_io) to start from and to take the "
                        "held parameters from; default: the seed bench")
    b.add_argument("--fit", nargs="+", metavar="NAME", default=list(bench.DEFAULT_FIT),
                   help=f"the fields to fit, each per joint (the rest held): any of "
                        f"{', '.join(bench.FITTABLE)}")
    b.add_argument("--channels", nargs="+", metavar="CHANNEL",
                   default=["position", "velocity"],
                   help=f"the measured signals fitted: any of {', '.join(bench.CHANNELS)}")
    b.add_argument("--segment-cycles", type=number(1, 100_000, integer=True),
                   default=bench.SEGMENT_CYCLES,
                   help="cycles per replayed segment: each starts from the measured state of "
                        "its first cycle (multiple shooting; as many as the log has: one "
                        "segment from the log's start)")
    b.add_argument("--max-evaluations", type=number(1, EVALUATIONS_MAX, integer=True),
                   default=40, help="the solver's limit on residual evaluations per fit")
    b.add_argument("--out", required=True, help="report folder")
    b.set_defaults(func=cmd_identify_bench)


def _log(option: str, folder):
    from jaxuvms.studies.identification import bench

    try:
        return bench.read_log(folder)
    except bench.LogError as exc:
        raise UsageError(f"{option} {folder}: {exc}") from None


def cmd_identify_bench(args) -> int:
    from jaxuvms.cli.common import set_precision

    set_precision("float64")
    from jaxuvms.dynamics import bench_arm, bench_io
    from jaxuvms.reports.identify_bench import write_identify_bench_report
    from jaxuvms.studies.identification import bench

    try:
        fields = bench.check_fields(args.fit)
    except ValueError as exc:
        raise UsageError(f"--fit: {exc}") from None
    bad = [c for c in args.channels if c not in bench.CHANNELS]
    if bad or len(set(args.channels)) != len(args.channels):
        raise UsageError(f"--channels: unknown or repeated channel "
                         f"{bad[0] if bad else args.channels!r}; allowed: "
                         f"{', '.join(bench.CHANNELS)}")
    if args.start is None:
        start = bench_arm.seed_bench()
    else:
        try:
            start = bench_io.load_bench(args.start)
        except (OSError, ValueError) as exc:  # FileNotFoundError, ModelFileError
            raise UsageError(f"--start: {exc}") from None
    log = _log("--log", args.log)
    held_out = None if args.held_out is None else _log("--held-out", args.held_out)
    if "load" in args.channels and log.load is None:
        raise UsageError(f"--channels load: the log {args.log} has no load columns "
                         f"(the run read no load)")
    out = writable_folder(args.out)
    try:
        result = bench.fit_bench(log, start, fields, tuple(args.channels),
                                 segment_cycles=min(args.segment_cycles, log.t.size - 1),
                                 max_evaluations=args.max_evaluations)
    except bench.LogError as exc:
        raise UsageError(f"--log {args.log}: {exc}") from None
    predicted = None if held_out is None else bench.predict_ise(result.params, held_out)
    written = write_identify_bench_report(result, log, start, out, held_out=held_out,
                                          predicted_ise=predicted)
    fit = result.fit
    print(f"identify bench: {len(fit.names)} numbers fitted ({len(result.held)} held: the log does "
          f"not determine them), {'converged' if fit.converged else 'NOT converged'} in "
          f"{fit.evaluations} evaluations; residual RMS {result.start_rms:.3g} -> "
          f"{fit.residual_rms:.3g} (in units of the quantisation noise)")
    undetermined = [name for name, entry in bench.fitted_values(result).items()
                    if not entry["determined"]]
    if undetermined:
        print(f"  not determined (relative std > {bench.MAX_RELATIVE_STD}; fitted, do not trust "
              f"the number): {', '.join(undetermined)}")
    if bench.model_error(result):
        print(f"  model error: the fitted residual RMS {fit.residual_rms:.3g} exceeds "
              f"{bench.MODEL_ERROR_RMS} noise std; the 95 % intervals measure the data's "
              f"scatter, not the model's bias")
    if predicted is not None:
        ratio = predicted / held_out.ise
        print("  held-out ISE predicted / measured per joint: "
              + ", ".join(f"{r:.3f}" for r in ratio))
    for path in written:
        print(f"  {path}")
    improved = fit.residual_rms < result.start_rms
    if not improved:
        print("identify bench: the fitted model does NOT fit the log better than the start "
              "model; do not use it")
    return 0 if fit.converged and improved else 1
