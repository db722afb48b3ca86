"""Statistics and outputs of a Monte Carlo sweep (issue 5, item 3).

Per member (``members.csv``, ``members_<controller>.npz``): the factor draws, ISE/IAE/max |e| per
entry of the task's error (``Task.coordinates``, units ``Task.units``), RMS effort per input,
total ISE ``Task.total_ise``, total RMS effort ``sqrt(sum_j rms_j^2)`` (RMS of |tau|), the
divergence flag and time, and per task:

- joint (Sec. 3.4.2): total ISE = sum over the nine coordinates (m^2 s and rad^2 s added as in
  the reproduce report); joint ISE (q1..q3);
- triangle (Sec. 4.2.4): total ISE = sum over the end-effector's x, y, z (m^2 s);
- force (Sec. 4.3.3): the error is ``[x, y, z (approach, t < 10 s), f_d - f_n (hold, t >= 10
  s)]`` (``scenarios.force_task_error``); total ISE is weighted, ``m^2 s + ISE_f / k^2`` (k =
  1e4 N/m, the plane's stiffness: a force error counted as the depth error that produces it).
  Besides it, in the units a force-control study uses: the hold-phase force ISE ``ISE_f``
  (N^2 s), the RMS normal-force error over the hold ``sqrt(ISE_f / T_hold)`` (N; ``T_hold`` the
  time of the steps with t >= 10 s), the max normal-force error over the hold (N) and the RMS
  tangential error ``sqrt((ISE_x + ISE_y) / T)`` (m, whole run). Both force errors cover the
  whole hold, the force transient after the approach included: they are not steady-state
  errors;
- triangle and force, on a floating base: the vehicle's drift, ``|p(T) - p(0)|`` (m), and its
  final speed ``|v(T)|`` (m/s): no reference holds the vehicle in these tasks, only the
  null-space damping of the task-space law, so an unmodelled constant force (buoyancy, the
  current) moves it, and a speed that has not decayed at the end means it still drifts.

Summary per controller (``summary.json``, ``report.md``), over the members that did not diverge
(a diverged member is frozen at its last valid state, so its ISE is truncated and would flatter
the statistics; it counts as a failure instead):

- mean, std (ddof 1), P50/P90/P95/P99 (linear interpolation between order statistics, NumPy's
  default), max with the draws of the worst member, CVaR(0.9) = ``VaR + E[(X - VaR)+] / (1 -
  alpha)`` with VaR the empirical alpha-quantile (Rockafellar & Uryasev 2000; the mean of the
  worst 10% when 10% of the sample is a whole number of members);
- failure probability ``k / n`` (``k`` diverged members of ``n``) with the 95% Wilson score
  interval and the exact (Clopper-Pearson) interval;
- first-order sensitivity of the total ISE to each factor, ``S_i ~ Var(E[Y | X_i]) / Var(Y)``,
  by an additive quadratic surrogate fitted to the sample itself (no extra design): least
  squares of ``Y`` on ``1, z_i, z_i^2`` for all factors at once (``z_i`` the factor's unit-cube
  coordinate minus 1/2), ``S_i`` the variance of factor ``i``'s fitted part over that of ``Y``.
  Fitting all factors jointly matters on a Sobol' sample: in 19 dimensions its 2-D projections
  are far from balanced at small ``n`` (at ``n = 64`` some pairs of coordinates fall in only 16 of
  the 8 x 8 cells of their top three bits), so a per-factor estimator (binned conditional means)
  attributes one factor's effect to another; the joint fit does not. It captures monotonic and
  U-shaped effects (an initial offset whose sign does not matter), not oscillating ones, and
  puts interactions in the residual. Under a factor without effect it reads about
  ``noise_level = 2 / (n - 1)`` (reported). Needs ``n >= 2 d + 17`` finite members; reliable from a
  few hundred. Spearman's rank correlation is reported beside it (signed, monotonic effects).

Figures (matplotlib optional, as in ``report.py``): histogram and box plot of the total ISE per
controller.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from jaxuvms.control.references import FORCE_TASK_APPROACH, FORCE_TASK_FORCE
from jaxuvms.reports.figures import pyplot
from jaxuvms.studies.constants import COORDINATES  # the nine inputs' names (tau, RMS effort)
from jaxuvms.studies.models import BASE_COORDINATES
from jaxuvms.studies.scenarios import get_task
from jaxuvms.studies.stats import (
    cvar,
    exact_interval,
    first_order_sensitivity,
    rank_correlation,
    wilson_interval,
)
from jaxuvms.studies.uncertainty import factor_values

QUANTILES = (50, 90, 95, 99)
CVAR_ALPHA = 0.9


def describe(x) -> dict:
    """mean, std, quantiles, max, CVaR(0.9) of a finite sample."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {"n": 0}
    d = {"n": int(x.size), "mean": float(x.mean()),
         "std": float(x.std(ddof=1)) if x.size > 1 else 0.0, "min": float(x.min())}
    d.update({f"p{q}": float(np.percentile(x, q)) for q in QUANTILES})
    d["max"] = float(x.max())
    d[f"cvar_{CVAR_ALPHA}"] = cvar(x, CVAR_ALPHA)
    return d


def hold_time(config) -> float:
    """Seconds of the force task's hold phase: the steps with ``t = k dt >= 10 s`` (s)."""
    k = np.arange(config.n_steps)
    return float(np.sum(k * config.dt >= FORCE_TASK_APPROACH) * config.dt)


def sweep_task(result: dict):
    """The ``Task`` a sweep ran: ``result["task"]`` (a model's, ``studies.sweep.model_task``),
    else its config's (a result made without one)."""
    return result["task"] if "task" in result else result["config"].scenario


def member_columns(result: dict, name: str) -> dict:
    """Per-member derived quantities of controller ``name`` (module docstring)."""
    m = result["members"][name]
    config = result["config"]
    task, dt = sweep_task(result), config.dt
    col = {
        "index": m["indices"],
        "values": factor_values(result["spec"], m["unit"]),
        "ise_total": task.total_ise(np.asarray(m["ise"], np.float64)),
    }
    if task.name == "joint":
        # the joints' columns: after the base's six on a floating base, all on a fixed one
        n_base = len(BASE_COORDINATES) \
            if tuple(task.coordinates[:6]) == BASE_COORDINATES else 0
        col["ise_joints"] = m["ise"][:, n_base:].sum(axis=1)
    if task.name == "force":
        hold = hold_time(config)
        col["ise_f_n_hold"] = np.asarray(m["ise"][:, 3], np.float64)
        col["rms_force_error_hold"] = np.sqrt(col["ise_f_n_hold"] / hold) if hold > 0 \
            else np.full(col["index"].shape, np.nan)
        col["max_force_error_hold"] = np.asarray(m["max_abs_error"][:, 3], np.float64)
        col["rms_tangential_error"] = np.sqrt(m["ise"][:, :2].sum(axis=1)
                                              / (config.n_steps * dt))
    if task.name != "joint" and result.get("floating", True):  # no reference holds the vehicle
        col["vehicle_drift_m"] = np.linalg.norm(np.asarray(m["zeta_change"][:, :3], np.float64),
                                                axis=1)
        col["vehicle_final_speed_m_s"] = np.linalg.norm(
            np.asarray(m["final_xi"][:, :3], np.float64), axis=1)
    col.update({
        "rms_effort_total": np.sqrt(np.sum(m["rms_effort"] ** 2, axis=1)),
        "diverged": m["diverged"].astype(bool),
        "diverged_at_s": np.where(m["diverged"], m["diverged_step"] * dt, np.nan),
    })
    return col


_NUMBERS = {3: "three", 4: "four", 9: "nine"}


def force_setpoint(task) -> float:
    """The normal force ``f_d`` (N) the force task holds: a model's (``ModelTask.describe``),
    else the seed's 200 N (Sec. 4.3.3)."""
    described = task.describe() if hasattr(task, "describe") else {}
    return float(described.get("f_d", FORCE_TASK_FORCE))


def ise_units(task) -> dict:
    """Units of the summary's quantities for ``task``."""
    squared = list(dict.fromkeys(f"{u}^2 s" for u in task.units))
    if task.weights is None:
        ise = (f"{' or '.join(squared)} (total: the sum of the "
               f"{_NUMBERS.get(task.n_errors, task.n_errors)})")
    else:
        ise = ("; ".join(f"{c}: {u}^2 s" for c, u in zip(task.coordinates, task.units))
               + " (total: weighted sum, weights " + ", ".join(
                   f"{c} {w:g}" for c, w in zip(task.coordinates, task.total_weights())) + ")")
    units = {"ise": ise, "rms_effort": "N or N m (total: sqrt of the sum of squares)"}
    if task.name == "force":
        f_d = force_setpoint(task)
        units.update({
            "ise_total": "m^2 s: ISE_x + ISE_y + ISE_z(approach) + ISE_f / k^2, k = 1e4 N/m "
                         "(the plane's stiffness): a force error counted as the depth error "
                         "that produces it",
            "ise_f_n_hold": f"N^2 s, normal-force error {f_d:g} N - f_n over the hold "
                            f"(t >= {FORCE_TASK_APPROACH:g} s)",
            "rms_force_error_hold": "N, sqrt(ise_f_n_hold / hold_time_s)",
            "max_force_error_hold": f"N, max |{f_d:g} N - f_n| over the hold",
            "rms_tangential_error": "m, sqrt((ISE_x + ISE_y) / duration)",
        })
    if task.name != "joint":
        units.update({
            "vehicle_drift_m": "m, |vehicle position at the end - at the start| (floating base)",
            "vehicle_final_speed_m_s": "m/s, |vehicle linear velocity| at the end (floating "
                                       "base)",
        })
    return units


def _described(result: dict) -> tuple:
    """The per-member quantities ``summarize`` describes, in report order."""
    task = sweep_task(result)
    if task.name == "joint":
        return "ise_total", "ise_joints", "rms_effort_total"
    drift = ("vehicle_drift_m", "vehicle_final_speed_m_s") if result.get("floating", True) \
        else ()
    if task.name == "force":
        return ("ise_total", "ise_f_n_hold", "rms_force_error_hold", "max_force_error_hold",
                "rms_tangential_error", *drift, "rms_effort_total")
    return "ise_total", *drift, "rms_effort_total"


def summarize(result: dict) -> dict:
    """JSON-ready summary of a complete sweep (module docstring)."""
    if not result["complete"]:
        raise ValueError("summarize: the sweep is incomplete; resume it first")
    spec, config = result["spec"], result["config"]
    task = sweep_task(result)
    names = list(spec.names)
    controllers = {}
    for name in config.controllers:
        col = member_columns(result, name)
        m = result["members"][name]
        ok = ~col["diverged"]
        n, k = int(col["diverged"].size), int(col["diverged"].sum())
        s = {key: describe(col[key][ok]) for key in _described(result)}
        s["ise_per_coordinate_mean"] = dict(zip(task.coordinates,
                                                m["ise"][ok].mean(0).tolist())) \
            if ok.any() else None
        if ok.any():
            worst = int(np.flatnonzero(ok)[np.argmax(col["ise_total"][ok])])
            s["worst_member"] = {
                "index": int(col["index"][worst]), "ise_total": float(col["ise_total"][worst]),
                "draws": dict(zip(names, col["values"][worst].tolist())),
            }
        s["failure"] = {"criterion": f"diverged (non-finite, |zeta| or |xi| entry >= "
                                     f"{config.max_abs:g}, gimbal lock)",
                        "members": n, "failures": k, "probability": k / n,
                        "wilson_95": list(wilson_interval(k, n)),
                        "exact_95": list(exact_interval(k, n))}
        if k:
            s["failure"]["diverged_members"] = col["index"][col["diverged"]].tolist()[:50]
        if ok.sum() >= 2 * spec.dim + 17:
            y = col["ise_total"][ok]
            s["sensitivity_ise_total"] = {
                "estimator": "first-order index from a joint additive quadratic least-squares "
                             "fit of the total ISE on every factor's unit-cube coordinate "
                             "(jaxuvms.sweep_report docstring); noise_level = 2/(n - 1) is what "
                             "a factor without effect reads; Spearman rank correlation beside it",
                "noise_level": 2 / (int(ok.sum()) - 1),
                "first_order": dict(zip(names, first_order_sensitivity(m["unit"][ok], y)
                                        .tolist())),
                "spearman": dict(zip(names, rank_correlation(col["values"][ok], y).tolist())),
            }
        controllers[name] = s
    out = {
        "scenario": result["manifest"]["scenario"],
        "config": result["manifest"]["config"],
        "spec": result["manifest"]["spec"],
        "gains_sha256": result["manifest"]["gains_sha256"],
        "units": ise_units(task),
        "statistics_over": "members that did not diverge; diverged members count as failures",
        "controllers": controllers,
        "timing": result["timing"],
    }
    if "model" in result["manifest"]:
        out["model"] = result["manifest"]["model"]
    if task.name == "force":
        out["hold_time_s"] = hold_time(config)
        out["force_setpoint_N"] = force_setpoint(task)
    return out


def summary_lines(summary: dict) -> list[str]:
    """One line per controller for the command line: total ISE statistics and failures (and,
    for the force task, the RMS force error over the hold)."""
    force = summary["config"]["task"] == "force"
    label = "weighted total ISE" if force else "total ISE"
    lines = []
    for name, s in summary["controllers"].items():
        tot, fail = s["ise_total"], s["failure"]
        stats = (f"{label} mean {tot['mean']:.3e}, P95 {tot['p95']:.3e}, "
                 f"CVaR0.9 {tot['cvar_0.9']:.3e}" if tot["n"] else "all diverged")
        if force and tot["n"]:
            f = s["rms_force_error_hold"]
            stats += f"; RMS force error (hold) mean {f['mean']:.3g} N, P95 {f['p95']:.3g} N"
        lines.append(f"{name:>10}: {stats}; diverged {fail['failures']}/{fail['members']} "
                     f"(95% Wilson [{fail['wilson_95'][0]:.3f}, {fail['wilson_95'][1]:.3f}])")
    return lines


def write_sweep_report(result: dict, summary: dict, out: Path) -> list[Path]:
    """``summary.json``, ``members.csv``, ``members_<controller>.npz``, ``report.md``, figures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    written.append(path)
    names = list(result["spec"].names)
    task = sweep_task(result)
    derived = [k for k in _described(result) if k != "rms_effort_total"]
    # one input per coordinate of the UVMS run (a model's names; a result made without them:
    # a joint-space task's errors are its coordinates, the Cartesian tasks drive the seed's nine)
    inputs = result.get("inputs") or (task.coordinates if task.name == "joint" else COORDINATES)
    path = out / "members.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["controller", "index", *names, *(f"ise_{c}" for c in task.coordinates),
                    *derived, *(f"rms_effort_{c}" for c in inputs),
                    "rms_effort_total", "diverged", "diverged_at_s"])
        for name in result["config"].controllers:
            col, m = member_columns(result, name), result["members"][name]
            for i in range(col["index"].size):
                w.writerow([name, int(col["index"][i]), *(f"{v:.9g}" for v in col["values"][i]),
                            *(f"{v:.9g}" for v in m["ise"][i]),
                            *(f"{col[k][i]:.9g}" for k in derived),
                            *(f"{v:.9g}" for v in m["rms_effort"][i]),
                            f"{col['rms_effort_total'][i]:.9g}", int(col["diverged"][i]),
                            "" if not col["diverged"][i] else f"{col['diverged_at_s'][i]:.6g}"])
    written.append(path)
    for name in result["config"].controllers:
        path = out / f"members_{name}.npz"
        col = member_columns(result, name)
        np.savez_compressed(path, factor_names=np.array(names),
                            coordinates=np.array(task.coordinates), **result["members"][name],
                            values=col["values"], ise_total=col["ise_total"],
                            rms_effort_total=col["rms_effort_total"])
        written.append(path)
    figures = _figures(result, out)
    written += figures
    path = out / "report.md"
    path.write_text(_markdown(summary, figures))
    written.append(path)
    return written


def _total_label(task) -> str:
    """Axis and column label of the total ISE of ``task``."""
    if task.name == "force":
        return "weighted total ISE (m^2 s + ISE_f / k^2)"
    return "total ISE (" + " + ".join(dict.fromkeys(f"{u}^2 s" for u in task.units)) + ")"


def _markdown(s: dict, figures: list) -> str:
    cfg = s["config"]
    task = get_task(cfg["task"])
    lines = [
        f"# Monte Carlo sweep of the {task.name} task"
        + (f" on {s['model']['name']} (sha256 {s['model']['sha256'][:12]})" if "model" in s
           else ""),
        "",
        f"{cfg['members']} members (indices {cfg['first_index']}..."
        f"{cfg['first_index'] + cfg['members'] - 1}), {cfg['duration']:g} s at dt = "
        f"{cfg['dt']:g} s ({cfg['n_steps']} steps, {cfg['method']}, {cfg['dtype']}), "
        f"{len(s['spec']['factors'])} uncertain factors sampled by {s['spec']['method']} "
        f"(seed {s['spec']['seed']}). {s['scenario']}. Statistics over the members that did not "
        "diverge; diverged members are failures.",
        "",
    ]
    if task.name == "force":
        lines += [
            "Error entries: end-effector x and y against the reference over the whole run, z "
            f"during the approach (t < {FORCE_TASK_APPROACH:g} s), and the normal-force error "
            f"{s.get('force_setpoint_N', FORCE_TASK_FORCE):g} N - f_n over the hold "
            f"(t >= {FORCE_TASK_APPROACH:g} s, {s['hold_time_s']:g} s "
            "here). The total ISE is **weighted**: " + s["units"]["ise_total"] + ". The force "
            "table below gives the force error in N: the hold-phase ISE_f (N^2 s), the RMS "
            "force error sqrt(ISE_f / hold time) and the max force error over the hold; both "
            "errors include the force transient after the approach: they are not steady-state "
            "errors.",
            "",
        ]
    if task.name == "triangle":
        lines += [
            "The error is the end-effector position only: a drift of the redundant coordinates "
            "(the plain J^T mapping's roll, Fig. 4.2) does not enter the ISE; it shows as a "
            f"divergence (an entry of zeta or xi beyond {cfg['max_abs']:g}) or in the RMS "
            "effort.",
            "",
        ]
    lines += [
        f"| controller | mean {_total_label(task)} | std | P50 | P90 | P95 | P99 | max | "
        "CVaR0.9 | RMS effort P95 | failures (95% Wilson) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in s["controllers"].items():
        t, e, f = c["ise_total"], c["rms_effort_total"], c["failure"]
        lo, hi = f["wilson_95"]
        if t["n"]:
            lines.append(f"| {name} | {t['mean']:.4g} | {t['std']:.3g} | {t['p50']:.4g} | "
                         f"{t['p90']:.4g} | {t['p95']:.4g} | {t['p99']:.4g} | {t['max']:.4g} | "
                         f"{t['cvar_0.9']:.4g} | {e['p95']:.4g} | {f['failures']}/{f['members']}"
                         f" [{lo:.3f}, {hi:.3f}] |")
        else:
            lines.append(f"| {name} | (all diverged) | | | | | | | | | {f['failures']}/"
                         f"{f['members']} [{lo:.3f}, {hi:.3f}] |")
    if task.name == "force":
        lines += ["", "| controller | mean ISE_f (N^2 s) | P95 ISE_f | mean RMS force error (N) | "
                  "P50 | P95 | max | max force error P50 (N) | P95 | "
                  "mean RMS tangential error (m) | P95 |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, c in s["controllers"].items():
            i, r, t = c["ise_f_n_hold"], c["rms_force_error_hold"], c["rms_tangential_error"]
            x = c["max_force_error_hold"]
            if i["n"]:
                lines.append(f"| {name} | {i['mean']:.4g} | {i['p95']:.4g} | {r['mean']:.4g} | "
                             f"{r['p50']:.4g} | {r['p95']:.4g} | {r['max']:.4g} | "
                             f"{x['p50']:.4g} | {x['p95']:.4g} | "
                             f"{t['mean']:.3g} | {t['p95']:.3g} |")
    for name, c in s["controllers"].items():
        if "worst_member" in c:
            w = c["worst_member"]
            draws = ", ".join(f"{k} {v:.4g}" for k, v in w["draws"].items())
            lines += ["", f"Worst {name} member: index {w['index']}, total ISE "
                      f"{w['ise_total']:.4g}; draws: {draws}."]
        if "sensitivity_ise_total" in c:
            sens = c["sensitivity_ise_total"]
            top = sorted(sens["first_order"].items(), key=lambda kv: -kv[1])[:5]
            lines += [f"Largest first-order sensitivities of {name}'s total ISE: " + ", ".join(
                f"{k} {v:.2f} (Spearman {sens['spearman'][k]:+.2f})" for k, v in top)
                + f" (a factor without effect reads up to ~{sens['noise_level']:.2f} at this "
                "sample size)."]
    lines.append("")
    if figures:
        lines += [f"![{p.stem}]({p.name})" for p in figures] + [""]
    else:
        lines += ["(No figures: matplotlib is not installed; `pip install jaxuvms[plot]`.)", ""]
    return "\n".join(lines)


def _figures(result: dict, out: Path) -> list[Path]:
    plt = pyplot()
    if plt is None:
        return []
    label = _total_label(sweep_task(result))
    names = list(result["config"].controllers)
    data = {}
    for name in names:
        col = member_columns(result, name)
        data[name] = col["ise_total"][~col["diverged"]]
    written = []
    fig, ax = plt.subplots(figsize=(7, 4))
    for name in names:
        x = data[name]
        if x.size:
            positive = x[x > 0]
            edges = np.geomspace(positive.min(), positive.max() * 1.0001, 30) \
                if positive.size > 1 and positive.max() > positive.min() else 20
            ax.hist(x, bins=edges, histtype="step", label=f"{name} (n={x.size})")
    ax.set_xscale("log")
    ax.set_xlabel(label)
    ax.set_ylabel("members")
    ax.legend()
    ax.set_title(f"Monte Carlo sweep of the {result['config'].task} task: total ISE per controller")
    path = out / "ise_histogram.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    fig, ax = plt.subplots(figsize=(7, 4))
    shown = [n for n in names if data[n].size]
    if shown:
        ax.boxplot([data[n] for n in shown], whis=(5, 95))
        ax.set_xticks(range(1, len(shown) + 1), shown)
    ax.set_yscale("log")
    ax.set_ylabel(f"{label}; whiskers P5-P95")
    ax.set_title(f"Monte Carlo sweep of the {result['config'].task} task: total ISE per controller")
    path = out / "ise_boxplot.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    return written
