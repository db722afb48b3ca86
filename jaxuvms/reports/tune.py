"""Report of ``jaxuvms tune``: gains file, curves, before/after held-out table, Markdown and JSON.

- ``tune_curves.png``: per controller, training loss vs forward-rollout equivalents for each
  gradient method (Adam, L-BFGS) and CMA-ES (best so far, and each generation's best) in one
  panel; each gradient method's gradient norm per iteration beside it.
- ``tune_report.md``: task, bounds, cost conversion, before/after on the held-out ensemble (mean
  and P90 of the task's weighted total ISE, ISE per error entry, RMS effort per joint-space
  input) for every method, and whether each gradient method reached CMA-ES's final loss with
  <= 1/4 of its rollout equivalents.
- ``tune.json``: everything above as numbers (histories included).
- ``gains.json``: the tuned gains (``jaxuvms.studies.gains``, format jaxuvms-gains/1), with
  the model they were tuned on when it is not the seed.

On a model (``result["model"]``) the report names it and its SHA-256, and the effort columns
are the model's joint-space inputs (``result["inputs"]``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxuvms.control.interface import flat_fields
from jaxuvms.studies.gains import save_gains
from jaxuvms.studies.tuning.accounting import method_curve
from jaxuvms.studies.tuning.config import EFFORT_RTOL

METHOD_LABELS = {"adam": "Adam", "lbfgs": "L-BFGS"}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    if hasattr(x, "__dataclass_fields__"):  # parameters, nested ones (FC's motion) by name
        return {f: _jsonable(np.asarray(v)) for f, v in flat_fields(x).items()}
    return x


def _curves(results, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 2, figsize=(11, 3.6 * len(results)), squeeze=False)
    for row, r in zip(axes, results):
        ratio = r["cost"]["grad_cost_ratio"]
        ax = row[0]
        for m in r["methods"]:
            eq, loss = method_curve(m, r[m], ratio)
            ax.plot(eq, loss, "o-" if m == "adam" else "^-", ms=3,
                    label=f"{METHOD_LABELS[m]} (1 gradient = {ratio:.1f} equivalents)")
        cma = r["cmaes"]
        if cma is not None and len(cma["evaluations"]):
            ax.plot(cma["evaluations"], cma["best_loss"], "s-", ms=3,
                    label=f"CMA-ES best so far (population {cma['popsize']})")
            ax.plot(cma["evaluations"], cma["generation_best"], ".", alpha=0.5,
                    label="CMA-ES generation best")
        ax.axhline(1.0, color="grey", lw=0.8, ls=":", label="dissertation's gains")
        ax.set_yscale("log")
        ax.set_xlabel("forward-rollout equivalents")
        ax.set_ylabel("training loss (default = 1)")
        ax.set_title(f"{r['controller']} on the {r['task']} task "
                     f"(trained as {r['training_controller']})")
        ax.legend(fontsize=8)
        ax = row[1]
        for m in r["methods"]:
            if len(r[m]["grad_norm"]):
                ax.semilogy(np.arange(len(r[m]["grad_norm"])), r[m]["grad_norm"],
                            "o-" if m == "adam" else "^-", ms=3, label=METHOD_LABELS[m])
        ax.axhline(r["config"]["clip_norm"], color="grey", lw=0.8, ls=":",
                   label="Adam's clip norm")
        ax.set_xlabel("iteration (one gradient each)")
        ax.set_ylabel("|gradient| (z units)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _markdown(results) -> str:
    lines = ["# Gain tuning (jaxuvms tune)", ""]
    for r in results:
        cfg, cost, cmp_ = r["config"], r["cost"], r["comparison"]
        ev = r["held_out"]
        lines += [
            f"## {r['controller']} ({r['task_title']})",
            "",
            *([] if r["model"] is None else [
                f"Model `{r['model']['name']}` (SHA-256 `{r['model']['sha256']}`), "
                "controllers' defaults `params_for(model)`, ensembles of "
                "`default_model_spec(model)`.", ""]),
            f"Task `{r['task']}`; total ISE = sum of the ISE of "
            + ", ".join(f"{c} ({u}^2 s)" + ("" if w == 1 else f" x {w:.3g}")
                        for c, u, w in zip(r["coordinates"], r["units"], r["weights"]))
            + ".",
            "",
            f"Trained as `{r['training_controller']}` on members {int(r['train_indices'][0])}.."
            f"{int(r['train_indices'][-1])} ({cfg['members']}), evaluated as "
            f"`{r['controller']}` on held-out members {int(r['held_out_indices'][0])}.."
            f"{int(r['held_out_indices'][-1])} ({cfg['held_out_members']}); horizon "
            f"{cfg['duration']:g} s at dt = {cfg['dt'] * 1e3:g} ms; loss = "
            + ("mean" if cfg["cvar"] == 0 else f"CVaR({cfg['cvar']:g})")
            + f" total ISE / defaults' + {cfg['effort_weight']:g} x sum_c huber(max(0, RMS "
            f"effort ratio_c - {1 - cfg['effort_margin']:g})), huber rounded below "
            f"{cfg['effort_smoothing']:g}.",
            "",
            f"Cost: forward loss {cost['forward_s']:.3g} s, value and gradient "
            f"{cost['gradient_s']:.3g} s (medians of {cost['repeats']}, same run): one gradient "
            f"= **{cost['grad_cost_ratio']:.2f} forward-rollout equivalents**. Compile: "
            f"forward {cost['forward_compile_s']:.0f} s, gradient {cost['gradient_compile_s']:.0f}"
            f" s. Wall time of the job {r['wall_s']:.0f} s.",
            "",
            "| gains | mean ISE | P90 ISE | max ISE | diverged | RMS effort "
            + ",".join(r["inputs"]) + " |",
            "|---|---|---|---|---|---|",
        ]
        for label, e in ev.items():
            eff = ", ".join(f"{v:.3g}" for v in e["mean_rms_effort_per_coordinate"])
            lines.append(f"| {label} | {e['mean_ise']:.4g} | {e['p90_ise']:.4g} | "
                         f"{e['max_ise']:.4g} | {e['diverged']}/{e['members']} | {eff} |")
        lines += ["", "Held-out mean ISE per error entry:", "",
                  "| gains | " + " | ".join(r["coordinates"]) + " |",
                  "|---|" + "---|" * len(r["coordinates"])]
        for label, e in ev.items():
            lines.append(f"| {label} | " + " | ".join(
                f"{v:.3g}" for v in e["mean_ise_per_coordinate"]) + " |")
        ratio = np.asarray(r["held_out_effort_ratio_per_coordinate"])
        inputs = r["inputs"]
        worst = int(np.argmax(ratio))
        raised = np.flatnonzero(ratio > 1 + EFFORT_RTOL)
        factors = r["held_out_ise_reduction_per_method"]
        lines += [
            "",
            "Held-out mean ISE reduction (default / tuned): " + ", ".join(
                f"{METHOD_LABELS[m]} x{factors[m]:.3g}" for m in r["methods"])
            + (f", CMA-ES x{ev['default']['mean_ise'] / ev['cmaes']['mean_ise']:.3g}"
               if "cmaes" in ev else "")
            + f". Tuned gains (written to gains.json): **{METHOD_LABELS[r['tuned_method']]}'s**"
            f" (lowest training loss)" + ("" if r["polish"] is None else ", polished")
            + f", x{r['held_out_ise_reduction']:.3g}; RMS effort "
            f"tuned/default per coordinate: max {ratio.max():.4f} ({inputs[worst]}); effort "
            + ("not raised on any coordinate." if raised.size == 0
               else "RAISED on " + ", ".join(f"{inputs[i]} (x{ratio[i]:.4f})"
                                             for i in raised) + "."),
            "",
        ]
        pol = r["polish"]
        if pol is not None:
            start = np.asarray(pol["start_effort_ratio"])
            end = np.asarray(pol["effort_ratio"][-1])
            lines += [
                f"Polish: {METHOD_LABELS[pol['start_method']]}'s best iterate used more effort "
                f"than allowed on the training ensemble (ratio {start.max():.4f} on "
                f"{inputs[int(np.argmax(start))]}), so L-BFGS continued from it for "
                f"{len(pol['loss']) - 1} iterations on the penalty with margin "
                f"{pol['margin']:g} (its rounded corner below the allowed effort): training ISE "
                f"part {pol['ise_loss'][0]:.4g} -> {pol['ise_loss'][-1]:.4g}, largest effort "
                f"ratio {end.max():.4f}; {pol['spent_values']} forward + "
                f"{pol['spent_gradients']} gradients = {pol['equivalents']:.0f} equivalents "
                "(not in the curves' budgets).", ""]
        cma = cmp_["cmaes"]
        if cma is not None:
            lines.append(
                f"CMA-ES (same loss, ensemble and parameterisation): final training loss "
                f"{cma['final_loss']:.4g} after {cma['equivalents']:.0f} equivalents"
                + ("" if cma["improved_on_defaults"] else
                   " - it never improved on the dissertation's gains (loss "
                   f"{cma['default_loss']:.4g}) within its budget, so the comparison says "
                   "little") + ".")
            lines.append("")
            for m in r["methods"]:
                c = cmp_["methods"][m]
                reach = c["equivalents_to_reach_cmaes_final"]
                verdict = ("never reached it" if reach is None else
                           f"reached it after {reach:.0f} equivalents "
                           f"({c['fraction_of_cmaes_equivalents']:.2f} of CMA-ES's)")
                lines.append(f"- {METHOD_LABELS[m]}: best training loss {c['final_loss']:.4g} "
                             f"after {c['equivalents']:.0f} equivalents spent; {verdict}. "
                             f"Target <= 1/4: **{'met' if c['meets_quarter_budget'] else 'NOT met'}"
                             "**.")
        else:
            lines.append("CMA-ES baseline skipped (budget 0).")
        lines.append("")
        lines.append("Tuned gains (bounds lo..hi):")
        lines.append("")
        tuned = flat_fields(r["tuned_params"])
        i = 0
        for f in r["bounds"]["fields"]:
            value = np.ravel(np.asarray(tuned[f]))
            lo = r["bounds"]["lo"][i:i + value.size]
            hi = r["bounds"]["hi"][i:i + value.size]
            i += value.size
            lines.append(f"- `{f}`: " + ", ".join(
                f"{v:.4g} [{a:.3g}..{b:.3g}]" for v, a, b in zip(value, lo, hi)))
        lines.append("")
    return "\n".join(lines)


def write_tune_report(results: list, out: Path) -> list:
    """Write the curves PNG, Markdown report and JSON into ``out``; return the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    try:
        written.append(_curves(results, out / "tune_curves.png"))
    except ImportError:  # plotting is the optional "plot" extra
        pass
    md = out / "tune_report.md"
    md.write_text(_markdown(results))
    js = out / "tune.json"
    js.write_text(json.dumps(_jsonable(results), indent=1) + "\n")
    return written + [md, js]


def write_tune_run(results: list, out: Path, model=None) -> list:
    """Write the files of a tuning run (``jaxuvms.studies.tuning.study.run_tune``'s results):
    ``gains.json`` (the tuned gains, with what produced them, for ``model``: the ``Model``
    the run tuned on, None for the seed), then ``write_tune_report``'s."""
    out = Path(out)
    meta = {"source": "jaxuvms tune", "mismatch": "default (nominal_model of the default plant)",
            "controllers": {r["controller"]: {
                "task": r["task"], "task_title": r["task_title"],
                "held_out_ise_reduction": r["held_out_ise_reduction"],
                "tuned_method": r["tuned_method"], "polished": r["polish"] is not None,
                "training_controller": r["training_controller"],
                "members": r["config"]["members"], "duration_s": r["config"]["duration"],
                "iterations": r["config"]["iterations"]} for r in results}}
    gains_path = save_gains(out / "gains.json", {r["controller"]: r["tuned_params"]
                                                for r in results}, meta, model)
    return [gains_path] + write_tune_report(results, out)
