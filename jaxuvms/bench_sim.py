"""The simulated AX-12A bench of Chapter 5: Sec. 5.5 trajectory, compensators, ISE vs Table 5.2.

Per sample k (t_k = k / rate_hz): the servos report ``measure(state)``, the compensator maps
(measurement, ``bench_reference(k)``) to a command, the goal is clipped to 0..1023 counts and
written with moving speed 0 (no speed limit), and the arm runs for one sample period with the
command held (``bench_step``, 1 ms substeps). All variants run side by side in one ``lax.scan``
on identical arms (the plant step is vmapped over them), so one compilation serves them all.

ISE per joint (5.21) is ``sum_{k=0}^{N-1} e_k^2 / rate_hz`` with ``N = duration * rate_hz``
samples at t = 0 .. duration - 1/rate_hz on the measured (quantised) positions: a left
rectangle rule over [0, duration); the sample at t = duration is not included.
"""

from __future__ import annotations

import functools
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import bench as laws
from jaxuvms.dynamics import bench_arm
from jaxuvms.report import pyplot

# Table 5.2, hardware ISE of the joint errors (rad^2 s), joints 1-4.
TABLE_5_2 = {
    "open": (0.0497, 0.0187, 0.0142, 0.0073),
    "pid": (0.0304, 0.0092, 0.0086, 0.0043),
    "nn": (0.0031, 0.0005, 0.0004, 0.0003),
}
# Variants simulated: name -> (law, parameter constructor (rate_hz, dtype)).
VARIANTS = {
    "open": ("open", lambda rate, dtype: laws.compensator("open").default_params(dtype)),
    "pid": ("pid", lambda rate, dtype: laws.pid_params(False, rate, dtype)),
    "pid_per_sample": ("pid", lambda rate, dtype: laws.pid_params(True, rate, dtype)),
    "nn": ("nn", lambda rate, dtype: laws.compensator("nn").default_params(dtype)),
    "torque": ("torque", lambda rate, dtype: laws.torque_params(rate, dtype)),
}


# Plant perturbations of the sensitivity table: label -> {field: factor}.
SENSITIVITY = {
    "compliance slope x0.5": {"compliance_slope": 0.5},
    "compliance slope x2": {"compliance_slope": 2.0},
    "static friction x0.5": {"static_friction": 0.5},
    "static friction x2": {"static_friction": 2.0},
    "no gravity": {"gravity": 0.0},
}


def initial_arm(rate_hz=laws.RATE_HZ) -> bench_arm.BenchState:
    """At rest on the trajectory's start q_s (the servos have been holding it)."""
    return bench_arm.initial_state(laws.bench_reference(0, rate_hz).position)


def clip_goal(goal):
    """Goal clipped to the servo range 0..1023 counts (what the hardware loop writes)."""
    return jnp.clip(goal, laws.GOAL_MIN_RAD, laws.GOAL_MAX_RAD)


@functools.lru_cache(maxsize=None)
def _rollout_fn(steps: tuple, n_samples: int, rate_hz: float):
    dt = 1.0 / rate_hz
    arm_step = jax.vmap(bench_arm.bench_step, in_axes=(None, 0, 0, None))

    def rollout(plant, law_params, law_states, arm):
        def body(carry, k):
            arms, states = carry
            meas = jax.vmap(bench_arm.measure, in_axes=(None, 0))(plant, arms)
            ref = laws.bench_reference(k, rate_hz)
            new_states, commands = [], []
            for i, step in enumerate(steps):
                m_i = bench_arm.BenchMeasurement(meas.position[i], meas.velocity[i])
                state_i, command = step(law_params[i], states[i], m_i, ref)
                new_states.append(state_i)
                commands.append(command)
            goal = clip_goal(jnp.stack([c.goal for c in commands]))
            limit = jnp.stack([c.torque_limit for c in commands])
            servo = bench_arm.ServoInput(goal, limit, jnp.zeros_like(goal))
            load = jax.vmap(bench_arm.present_load, in_axes=(None, 0, 0))(plant, arms, servo)
            error = ref.position[None] - meas.position
            record = dict(measured=meas.position, true=arms.q, goal=goal, torque_limit=limit,
                          load=load, error=error, reference=ref.position)
            return (arm_step(plant, arms, servo, dt), tuple(new_states)), record

        n = len(steps)
        arms = bench_arm.BenchState(jnp.broadcast_to(arm.q, (n,) + arm.q.shape),
                                    jnp.broadcast_to(arm.dq, (n,) + arm.dq.shape))
        _, records = jax.lax.scan(body, (arms, tuple(law_states)), jnp.arange(n_samples))
        records["ise"] = jnp.sum(records["error"] ** 2, axis=0) / rate_hz  # (variants, 4)
        return records

    return jax.jit(rollout)


def simulate(plant, laws_and_params, duration=20.0, rate_hz=laws.RATE_HZ, arm=None):
    """Run ``[(law_name, params), ...]`` side by side on ``plant`` for ``duration`` s.

    Returns a dict of stacked records: ``measured``, ``true``, ``goal``, ``torque_limit``,
    ``load``, ``error`` (samples, variants, 4), ``reference`` (samples, 4) and ``ise``
    (variants, 4). Differentiable in ``plant`` and the law parameters.
    """
    n_samples = int(round(duration * rate_hz))
    comps = [laws.compensator(name) for name, _ in laws_and_params]
    params = tuple(p for _, p in laws_and_params)
    states = tuple(c.init(p) for c, p in zip(comps, params))
    arm = initial_arm(rate_hz) if arm is None else arm
    fn = _rollout_fn(tuple(c.step for c in comps), n_samples, float(rate_hz))
    return fn(plant, params, states, arm)


def run_bench(duration=20.0, rate_hz=laws.RATE_HZ, dtype=None, plant=None,
              variants=tuple(VARIANTS), sensitivity=True) -> dict:
    """Simulate the Chapter 5 bench for ``variants`` (default: all of ``VARIANTS``).

    Returns numpy arrays per variant and the ISE table beside Table 5.2 with ratios; with
    ``sensitivity`` also the ISE of every variant on the perturbed plants of ``SENSITIVITY``
    (same compiled rollout, so it costs run time only).
    """
    plant = bench_arm.seed_bench(dtype) if plant is None else plant
    for name in variants:
        if name not in VARIANTS:
            raise ValueError(f"variants: each must be one of {tuple(VARIANTS)}, got {name!r}")
    chosen = [(VARIANTS[v][0], VARIANTS[v][1](rate_hz, dtype)) for v in variants]
    start = time.perf_counter()
    records = jax.device_get(simulate(plant, chosen, duration, rate_hz))
    elapsed = time.perf_counter() - start
    n_samples = records["error"].shape[0]
    result = {
        "duration": float(duration), "rate_hz": float(rate_hz), "n_samples": n_samples,
        "time": np.arange(n_samples) / rate_hz,
        "reference": np.asarray(records["reference"]),
        "variants": {},
        "elapsed_s": elapsed,
        "dtype": str(jnp.asarray(plant.link_mass).dtype),
    }
    for i, name in enumerate(variants):
        result["variants"][name] = {
            key: np.asarray(records[key][:, i]) for key in
            ("measured", "true", "goal", "torque_limit", "load", "error")}
        result["variants"][name]["ise"] = np.asarray(records["ise"][i])
    if "torque" in variants:
        torque = dict(chosen)["torque"]
        q_start = laws.bench_reference(0, rate_hz).position
        inertia = np.diag(np.asarray(bench_arm.mass_matrix(torque.nominal, q_start)))
        result["torque_mode"] = {
            "nominal_inertia_at_start_kg_m2": inertia,
            "feedback_stiffness_N_m_per_rad": np.asarray(torque.k_p) * inertia,
            "friction_estimate_N_m": np.asarray(torque.friction),
        }
    if sensitivity:
        result["sensitivity"] = {}
        for label, factors in SENSITIVITY.items():
            perturbed = plant.replace(**{k: getattr(plant, k) * f for k, f in factors.items()})
            ise = np.asarray(simulate(perturbed, chosen, duration, rate_hz)["ise"])
            result["sensitivity"][label] = {n: ise[i] for i, n in enumerate(variants)}
        result["elapsed_s"] = time.perf_counter() - start
    result["summary"] = summarise(result)
    return result


def ise_from_errors(errors, rate_hz):
    """``sum_k e_k^2 / rate_hz`` per joint from errors (samples, 4)."""
    return np.sum(np.asarray(errors, dtype=np.float64) ** 2, axis=0) / rate_hz


def summarise(result: dict) -> dict:
    """ISE per variant and joint, Table 5.2, and the simulated vs hardware ratios."""
    ise = {name: [float(x) for x in v["ise"]] for name, v in result["variants"].items()}
    ratios = {}
    for a, b in (("open", "nn"), ("pid", "nn"), ("open", "pid"), ("pid_per_sample", "nn"),
                 ("open", "pid_per_sample")):
        if a in ise and b in ise:
            sim = [x / y if y > 0 else math.inf for x, y in zip(ise[a], ise[b])]
            hw_b = "pid" if b == "pid_per_sample" else b
            hw_a = "pid" if a == "pid_per_sample" else a
            hw = [x / y for x, y in zip(TABLE_5_2[hw_a], TABLE_5_2[hw_b])]
            ratios[f"{a}/{b}"] = {"simulated": sim, "hardware": hw}
    sensitivity = {label: {n: [float(x) for x in v] for n, v in rows.items()}
                   for label, rows in result.get("sensitivity", {}).items()}
    max_error = {name: [float(x) for x in np.degrees(np.abs(v["error"]).max(axis=0))]
                 for name, v in result["variants"].items()}
    torque_mode = {k: [float(x) for x in v] for k, v in result.get("torque_mode", {}).items()}
    return {
        "ise_rad2_s": ise,
        "max_abs_error_deg": max_error,
        "torque_mode": torque_mode,
        "sensitivity_ise_rad2_s": sensitivity,
        "table_5_2_rad2_s": {k: list(v) for k, v in TABLE_5_2.items()},
        "ratios": ratios,
        "ise_rule": ("sum over k = 0..N-1 of e_k^2 / rate_hz on measured (quantised) "
                     "positions; the sample at t = duration is excluded"),
        "duration_s": result["duration"], "rate_hz": result["rate_hz"],
        "n_samples": result["n_samples"], "dtype": result["dtype"],
        "elapsed_s": result["elapsed_s"],
    }


_EXPLANATION = """\
## Why the simulated NN gain is smaller than the hardware's

The ordering NN < PID < open loop is reproduced, but the neural compensator's advantage is not
the table's >= 15x over open loop and 8-20x over PID. For small errors the RBF features are
``h(e) ~ [3e-4, 0.135, 1, 0.135, 3e-4]`` (centres -2..2, width 1, |e| << 1 rad), so
``W^T h`` with the update (5.14) is one integral action per joint:
``p_neural,k ~ gamma ||h(0)||^2 sum_{j<k} e_j``, about 0.031 per sample, 0.5 1/s at 16 Hz.
That integrator has to unwind the friction and compliance-slope lag, which changes sign at the
start and at the 10 s reversal; while it does, the error is as large as open loop. An integral
action only drives the ISE 15-20x down when the error is mostly a constant offset, which a
model with symmetric friction and compliance does not produce. The model was not tuned to hit
Table 5.2; its servo settings are the factory defaults (margin 1, slope 32, punch 32 counts)
and the friction is the text's estimate. The sensitivity table shows what sets the ISE: the
compliance slope and the static friction; gravity matters little. They scale the open-loop
and the NN errors alike, so they move the absolute values, not the NN's advantage.

The PID's discrete form decides its result: with ``K_i sum(e) T + K_d delta(e) / T`` at
T = 1/16 s (textbook form, default) the derivative gain is 0.8 per sample and acts on
quantised measurements; the per-sample form ``K_i sum(e) + K_d delta(e)`` is a far stronger
integrator (1.6 1/s) and can beat the NN.

Torque mode writes ``(0 or 1023 counts, |tau|)`` each sample; the servo's drive limit then sets
the torque, less its back EMF (``stall_torque dq / no_load_speed``), which the law does not
model: this is the "unknown torque control scheme inside the servo" of Sec. 5.5.3. Its gains
act through the nominal inertia of Table 5.1, which is small: the position feedback
``K_p diag(M)`` above is of the order of the static friction per radian on joints 1 and 4,
and the coupling through the full M lets the errors of joints 2-4 cancel in each other's
torque, so joints stick until errors of tens of degrees build up. The text reports large
torque-mode errors too (Sec. 5.5.3); the simulated ones are not a reproduction of its
Figs. 5.14-5.17, which have no numbers in the text.
"""


def _markdown(summary: dict) -> str:
    ise = summary["ise_rad2_s"]
    hw = summary["table_5_2_rad2_s"]
    names = list(ise)
    lines = [
        "# Simulated AX-12A bench (Chapter 5)",
        "",
        f"Trajectory of Sec. 5.5.1, {summary['duration_s']:g} s at {summary['rate_hz']:g} Hz "
        f"({summary['n_samples']} samples), {summary['dtype']}, all runs took "
        f"{summary['elapsed_s']:.1f} s (including compilation). ISE: {summary['ise_rule']}. "
        "Variants: open loop, PID on the input in the textbook form (seconds) and in the "
        "per-sample form, the neural position compensator, and torque mode.",
        "",
        "## ISE of the joint errors (rad^2 s): simulation beside Table 5.2 (hardware)",
        "",
        "| joint | " + " | ".join(f"sim {n}" for n in names) + " | "
        + " | ".join(f"hw {n}" for n in hw) + " |",
        "|---|" + "---|" * (len(names) + len(hw)),
    ]
    for j in range(4):
        lines.append(f"| {j + 1} | " + " | ".join(f"{ise[n][j]:.4g}" for n in names) + " | "
                     + " | ".join(f"{hw[n][j]:.4g}" for n in hw) + " |")
    lines += ["", "Maximum |error| (deg), joints 1-4: "
              + "; ".join(f"{n} {_joints(v)}" for n, v in summary["max_abs_error_deg"].items())
              + "."]
    if summary["torque_mode"]:
        tm = summary["torque_mode"]
        lines += ["", "Torque mode at q_s: nominal inertia diag(M) "
                  f"{_joints(tm['nominal_inertia_at_start_kg_m2'])} kg m^2, feedback stiffness "
                  f"K_p diag(M) {_joints(tm['feedback_stiffness_N_m_per_rad'])} N m/rad, "
                  f"static friction estimate {_joints(tm['friction_estimate_N_m'])} N m."]
    lines += ["", "## Ratios", "", "| ratio | joint | simulated | hardware |", "|---|---|---|---|"]
    for key, r in summary["ratios"].items():
        for j in range(4):
            lines.append(f"| {key} | {j + 1} | {r['simulated'][j]:.3g} | {r['hardware'][j]:.3g} |")
    if summary["sensitivity_ise_rad2_s"]:
        lines += ["", "## Sensitivity of the simulated ISE to the plant (rad^2 s, joints 1-4)", "",
                  "| plant | " + " | ".join(names) + " |", "|---|" + "---|" * len(names),
                  "| seed | " + " | ".join(_joints(ise[n]) for n in names) + " |"]
        for label, rows in summary["sensitivity_ise_rad2_s"].items():
            lines.append(f"| {label} | " + " | ".join(_joints(rows[n]) for n in names) + " |")
    lines += ["", _EXPLANATION]
    return "\n".join(lines) + "\n"


def _joints(values):
    return " / ".join(f"{x:.3g}" for x in values)


def write_bench_report(result: dict, out_dir) -> list[Path]:
    """Write ``bench_summary.json``, ``bench_report.md`` and PNG figures (if matplotlib)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = result["summary"]
    written = []
    path = out / "bench_summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    written.append(path)
    path = out / "bench_report.md"
    path.write_text(_markdown(summary))
    written.append(path)
    return written + _figures(result, out)


def _figures(result: dict, out: Path) -> list[Path]:
    plt = pyplot()
    if plt is None:
        return []
    t, ref, variants = result["time"], result["reference"], result["variants"]
    position_modes = [n for n in ("open", "pid", "pid_per_sample", "nn") if n in variants]
    written = []

    def joint_grid(title, fname, plot):
        fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
        for j, ax in enumerate(axes.ravel()):
            plot(ax, j)
            ax.set_title(f"joint {j + 1}")
            ax.grid(alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("t (s)")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(title)
        fig.tight_layout()
        path = out / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    def positions(ax, j):
        ax.plot(t, np.degrees(ref[:, j]), "k--", lw=1.0, label="desired")
        for n in position_modes:
            ax.plot(t, np.degrees(variants[n]["measured"][:, j]), lw=1.0, label=n)
        ax.set_ylabel("deg")

    def errors(ax, j):
        for n in position_modes:
            ax.plot(t, np.degrees(variants[n]["error"][:, j]), lw=1.0, label=n)
        ax.set_ylabel("error (deg)")

    if position_modes:
        joint_grid("Joint response, position control (cf. Figs. 5.23-5.26)",
                   "bench_positions.png", positions)
        joint_grid("Joint error, position control (cf. Figs. 5.27-5.30)",
                   "bench_errors.png", errors)
    if "torque" in variants:
        tv = variants["torque"]

        def torque_mode(ax, j):
            ax.plot(t, np.degrees(ref[:, j]), "k--", lw=1.0, label="desired")
            ax.plot(t, np.degrees(tv["measured"][:, j]), lw=1.0, label="measured")
            ax.set_ylabel("deg")
            twin = ax.twinx()
            sign = np.where(tv["goal"][:, j] < 0.0, -1.0, 1.0)
            twin.plot(t, sign * tv["torque_limit"][:, j] * 1.5, "C3", lw=0.6, alpha=0.6)
            twin.set_ylabel("commanded torque (N m)", color="C3")

        joint_grid("Torque mode: response and commanded torque (cf. Figs. 5.10-5.21)",
                   "bench_torque_mode.png", torque_mode)
    return written
