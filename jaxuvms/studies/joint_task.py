"""The Chapter 3 joint task (Sec. 3.4) for BS, NN and DL, and a check of the text's findings.

Every controller runs the joint task of Sec. 3.4.2 (vehicle holds the zero pose, joints follow
(3.85)) against the true plant, knowing only its own nominal model:

- ``default`` mismatch (``jaxuvms.control.mismatch``): the nominal model's added mass and
  vehicle damping 30% low, link drag 50% low, volumes 2% low, masses 5% high, and a 0.2 m/s
  current along inertial x that no controller knows;
- ``matched``: nominal model = plant, still water.

The members of one controller (both mismatches, for DL the printed ``mu = 150`` variant, and
with ``gains_file`` the gains read from it, e.g. tuned by ``jaxuvms tune``, under the default
mismatch) run as one vmapped ``closed_loop``. The findings of Sec. 3.5 are then measured on the sampled
trajectories (``assess_findings``) with fixed, stated criteria; nothing is tuned to make them
hold. The default horizon is two periods of (3.85) (40 s): whether "similar tracking errors
occur in every period" can only be judged over two.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import (
    CONTROLLERS,
    PRINTED_MU,
    nominal_model,
    scenario_plant,
)
from jaxuvms.control.references import JOINT_TASK_FREQUENCY
from jaxuvms.control.sliding_mode import default_params as dl_default_params
from jaxuvms.dynamics import DEFAULT_DT, State
from jaxuvms.studies.constants import COORDINATES
from jaxuvms.studies.gains import load_gains
from jaxuvms.studies.sampled import SampledRun, sampled_span
from jaxuvms.studies.scenarios import TASKS

PERIOD = 2 * np.pi / JOINT_TASK_FREQUENCY  # 20 s, the period of (3.85)
JOINT_CONTROLLERS = ("BS", "NN", "DL")
# numbers stored per sample and run (t, zeta, zeta_d, tau, xi), on the device and on the host
JOINT_SAMPLE_VALUES = 2 * 37
# BS start-up finding: oscillating part = error minus its centred moving average over this
# window; its RMS before STARTUP_EARLY is compared with its RMS from STARTUP_LATER on
OSCILLATION_WINDOW = 0.5  # s
STARTUP_EARLY = 2.0  # s
STARTUP_LATER = 5.0  # s
# the shortest run that has oscillating-part samples from STARTUP_LATER on (half a window
# after it, and room for the sample spacing)
STARTUP_MIN_DURATION = STARTUP_LATER + OSCILLATION_WINDOW
# BS steady-state finding: judged over the last quarter of the run, which must begin after the
# start-up (STARTUP_LATER)
STEADY_FROM = 0.75  # of the run
STEADY_MIN_DURATION = STARTUP_LATER / STEADY_FROM


@dataclass(frozen=True)
class JointTaskConfig(SampledRun):
    duration: float = 2 * PERIOD  # s
    dt: float = DEFAULT_DT  # s; BS and DL need <= 1 ms (SPEC section 5)
    sample_rate: float = 100.0  # Hz of the stored trajectories
    controllers: tuple = JOINT_CONTROLLERS
    printed_mu_variant: bool = True  # also run DL with the printed mu = 150
    gains_file: str | None = None  # jaxuvms-gains/1 JSON: also run its controllers' gains

    DT_MAX = 0.01  # s

    @property
    def n_runs(self) -> int:
        """Members of all controllers (``_members``), counting one gains-file run for each."""
        return sum(2 + (name == "DL" and self.printed_mu_variant)
                   + (self.gains_file is not None) for name in self.controllers)

    def validate(self):
        self._check_sampling()
        if self.gains_file is not None:
            self._check([("gains_file", Path(self.gains_file).is_file(), "an existing file")])
        unknown = [c for c in self.controllers if c not in JOINT_CONTROLLERS]
        if unknown or not self.controllers:
            raise ValueError(f"controllers: must be a non-empty subset of {JOINT_CONTROLLERS}, "
                             f"got {self.controllers}")
        return self


def _members(name: str, config: JointTaskConfig, dtype, file_gains: dict):
    """(label, mismatch, controller params) of every run of controller ``name``."""
    controller = CONTROLLERS[name]
    members = [(name, "default", controller.default_params(dtype)),
               (name, "matched", controller.default_params(dtype))]
    if name == "DL" and config.printed_mu_variant:
        members.append((f"DL (mu={PRINTED_MU:g})", "default",
                        dl_default_params(dtype, mu=PRINTED_MU)))
    if name in file_gains:
        members.append((f"{name} (gains file)", "default", file_gains[name]))
    return members


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def run_joint_task(config: JointTaskConfig = JointTaskConfig(), dtype=jnp.float64) -> dict:
    """Run every configured controller on the joint task; host (NumPy) results and findings."""
    config.validate()
    file_gains = load_gains(config.gains_file, dtype) if config.gains_file else {}
    runs = [r for name in config.controllers
            for r in run_joint_controller(name, config, dtype, file_gains)]
    return joint_task_result(config, runs, dtype)


def joint_task_result(config: JointTaskConfig, runs: list, dtype) -> dict:
    """``run_joint_task``'s result from the runs of every controller (``run_joint_controller``,
    in ``config.controllers``' order): the findings measured on them."""
    return {"config": config, "dtype": jnp.dtype(dtype).name, "runs": runs,
            "findings": {m: assess_findings(runs, config, m) for m in ("default", "matched")},
            "backend": jax.default_backend()}


def run_joint_controller(name: str, config: JointTaskConfig, dtype, file_gains: dict) -> list:
    """The runs of controller ``name`` (its members: ``_members``), one vmapped
    ``closed_loop``; ``file_gains`` the gains file's params (``load_gains``) or ``{}``."""
    task = TASKS["joint"]
    dt = jnp.asarray(config.dt, dtype)
    state0 = State(task.initial_zeta(dtype), jnp.zeros(9, dtype))
    controller = CONTROLLERS[name]
    members = _members(name, config, dtype, file_gains)
    plants = [scenario_plant(m, dtype) for _, m, _ in members]
    nominals = [nominal_model(p, m) for p, (_, m, _) in zip(plants, members)]
    start = time.perf_counter()
    res = jax.vmap(lambda c, n, p: task.run(
        controller, c, n, p, state0, config.n_steps, dt, decimation=config.decimation))(
        _stack([c for _, _, c in members]), _stack(nominals), _stack(plants))
    res = jax.device_get(res)
    wall = time.perf_counter() - start
    runs = []
    for i, (label, mismatch, _) in enumerate(members):
        runs.append({
            "label": label,
            "controller": name,
            "mismatch": mismatch,
            "t": np.asarray(res.t[i]),
            "zeta": np.asarray(res.zeta[i]),
            "zeta_d": np.asarray(res.zeta_d[i]),
            "tau": np.asarray(res.tau[i]),
            "ise": np.asarray(res.metrics.ise[i]),
            "iae": np.asarray(res.metrics.iae[i]),
            "max_abs_error": np.asarray(res.metrics.max_abs_error[i]),
            "rms_effort": np.asarray(res.metrics.rms_effort[i]),
            "diverged": bool(res.diverged[i]),
            "diverged_at_s": float(res.diverged_step[i]) * config.dt,
            "wall_s_batch": wall,
        })
    return runs


def _run(runs, label, mismatch):
    for r in runs:
        if r["label"] == label and r["mismatch"] == mismatch:
            return r
    return None


def _error(run):
    return run["zeta_d"] - run["zeta"]


def _period_similarity(t, e, skip):
    """Pearson r and RMS ratio per column of ``e`` between the second and the first period of
    (3.85), leaving out the first ``skip`` seconds of each period."""
    a = e[(t >= skip) & (t < PERIOD)]
    b = e[(t >= PERIOD + skip) & (t < 2 * PERIOD)]
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    corr = [float(np.corrcoef(a[:, j], b[:, j])[0, 1]) for j in range(e.shape[1])]
    rms = [float(np.sqrt(np.mean(b[:, j] ** 2) / np.mean(a[:, j] ** 2)))
           for j in range(e.shape[1])]
    return corr, rms


def _oscillating_part(t, x, width):
    """``x`` minus its centred ``width``-sample moving average, where the full window fits
    (no edge bias), with the matching times."""
    kernel = np.ones(width) / width
    mean = np.stack([np.convolve(col, kernel, mode="valid") for col in x.T], axis=1)
    lo = (width - 1) // 2
    return t[lo:lo + len(mean)], x[lo:lo + len(mean)] - mean


def assess_findings(runs: list, config: JointTaskConfig, mismatch: str = "default") -> list:
    """The four findings of Sec. 3.5 (p. 3.4.4 and the chapter summary), measured.

    Each run holds at least two samples (``JointTaskConfig`` refuses shorter runs); a finding
    the run is too short for has ``reproduced`` None and says the length it needs.

    Criteria:
    1. BS steady-state error: mean heave error over the last quarter of the run above 1 mm and
       10x that of NN and of DL; needs a run whose last quarter begins after the 5 s start-up
       (``STEADY_MIN_DURATION``, 6.67 s), otherwise not assessed.
    2. BS start-up fluctuations: on at least two joints, the oscillating part of the error
       (error minus its centred 0.5 s moving average) has an RMS over the first 2 s at least three
       times its RMS after 5 s; needs a run of 5.5 s (``STARTUP_MIN_DURATION``), otherwise
       not assessed. (A first criterion compared plain amplitudes, max |e| in the
       first second vs after 2 s; the first run showed that the start-up transient is an
       oscillation smaller than BS's later gravity-driven error, so it tested the wrong thing.
       Both numbers are reported.)
    3. NN repeats its error every period: on every joint, the error over the second period
       correlates with the first (Pearson r > 0.9) with RMS ratio in [0.5, 2]; needs two
       periods (40 s), otherwise not assessed. "partly" when this holds on some joint only
       once the first 2 s of each period (NN's start-up transient from W0) are left out.
    4. DL smallest errors: DL's ISE is the smallest of the three on every joint coordinate and
       in the sum over all nine.
    """
    out = []
    bs, nn, dl = (_run(runs, name, mismatch) for name in JOINT_CONTROLLERS)

    def finding(key, text, reproduced, evidence, **numbers):
        out.append({"key": key, "finding": text, "reproduced": reproduced,
                    "evidence": evidence, "numbers": numbers})

    def not_assessed(key, text, needs, span):
        finding(key, text, None, f"needs a run of >= {needs:.3g} s, this one covers {span:g} s")

    if bs and nn and dl and sampled_span(bs["t"]) < STEADY_MIN_DURATION:
        not_assessed("bs_steady_state_error", "BS leaves a steady-state error",
                     STEADY_MIN_DURATION, sampled_span(bs["t"]))
    elif bs and nn and dl:
        t = bs["t"]
        late = t >= STEADY_FROM * t[-1]
        heave = {r["controller"]: float(np.mean(np.abs(_error(r)[late, 2]))) for r in (bs, nn, dl)}
        ok = heave["BS"] > 1e-3 and heave["BS"] > 10 * max(heave["NN"], heave["DL"])
        finding("bs_steady_state_error", "BS leaves a steady-state error", ok,
                f"mean |heave error| over t >= {STEADY_FROM * t[-1]:.0f} s: BS "
                f"{heave['BS'] * 1e3:.2f} mm,"
                f" NN {heave['NN'] * 1e3:.3g} mm, DL {heave['DL'] * 1e3:.3g} mm",
                mean_abs_heave_error_m=heave)

    if bs and nn and dl and sampled_span(bs["t"]) < STARTUP_MIN_DURATION:
        not_assessed("bs_startup_transient", "BS shows fluctuations when the joints start to "
                     "move", STARTUP_MIN_DURATION, sampled_span(bs["t"]))
    elif bs and nn and dl:
        t = bs["t"]
        e = _error(bs)[:, 6:]
        spacing = t[1] - t[0]
        tw, wiggle = _oscillating_part(t, e, max(1, int(round(OSCILLATION_WINDOW / spacing))))
        early_rms = np.sqrt(np.mean(wiggle[tw < STARTUP_EARLY] ** 2, axis=0))
        later_rms = np.sqrt(np.mean(wiggle[tw >= STARTUP_LATER] ** 2, axis=0))
        ratio = early_rms / np.maximum(later_rms, 1e-15)
        early_max = np.abs(e[t < 1.0]).max(axis=0)
        later_max = np.abs(e[t >= 2.0]).max(axis=0)
        finding("bs_startup_transient", "BS shows fluctuations when the joints start to move",
                bool(np.sum(ratio >= 3.0) >= 2),
                "RMS of the oscillating joint error, t < 2 s vs t >= 5 s: " + ", ".join(
                    f"q{j + 1} {early_rms[j] * 1e3:.3f}/{later_rms[j] * 1e3:.3f} mrad "
                    f"(x{ratio[j]:.1f})" for j in range(3))
                + "; the start-up peak is not larger than the later error (max |e| t < 1 s vs "
                "t >= 2 s: " + ", ".join(f"q{j + 1} {early_max[j] * 1e3:.2f}/"
                                        f"{later_max[j] * 1e3:.2f} mrad" for j in range(3)) + ")",
                oscillation_rms_early_rad=early_rms.tolist(),
                oscillation_rms_later_rad=later_rms.tolist(), oscillation_ratio=ratio.tolist(),
                max_abs_error_first_second_rad=early_max.tolist(),
                max_abs_error_after_2s_rad=later_max.tolist())

    if nn:
        t = nn["t"]
        span = sampled_span(t)
        if span >= 2 * PERIOD - 1e-9:
            e = _error(nn)[:, 6:]
            corr, rms = _period_similarity(t, e, skip=0.0)
            corr_late, rms_late = _period_similarity(t, e, skip=2.0)
            ok = all(c > 0.9 for c in corr) and all(0.5 <= r <= 2 for r in rms)
            late = [c > 0.9 and 0.5 <= r <= 2 for c, r in zip(corr_late, rms_late)]
            verdict = True if ok else ("partly" if any(late) else False)
            finding("nn_periodic_error", "NN repeats a similar joint error every period", verdict,
                    "second vs first period of (3.85): " + ", ".join(
                        f"q{j + 1} r = {corr[j]:.2f}, RMS ratio {rms[j]:.2f}" for j in range(3))
                    + "; without the first 2 s of each period: " + ", ".join(
                        f"q{j + 1} r = {corr_late[j]:.2f}, RMS ratio {rms_late[j]:.2f}"
                        for j in range(3)),
                    correlation=corr, rms_ratio=rms, correlation_after_2s=corr_late,
                    rms_ratio_after_2s=rms_late)
        else:
            not_assessed("nn_periodic_error", "NN repeats a similar joint error every period",
                         2 * PERIOD, span)

    if bs and nn and dl:
        ise = {r["controller"]: r["ise"] for r in (bs, nn, dl)}
        joints_ok = all(ise["DL"][j] < min(ise["BS"][j], ise["NN"][j]) for j in range(6, 9))
        total = {k: float(np.sum(v)) for k, v in ise.items()}
        smallest = sum(int(ise["DL"][j] < min(ise["BS"][j], ise["NN"][j])) for j in range(9))
        finding("dl_smallest_errors", "DL keeps the errors smallest",
                joints_ok and total["DL"] < min(total["BS"], total["NN"]),
                f"DL has the smallest ISE on {smallest} of 9 coordinates; total ISE BS "
                f"{total['BS']:.3g}, NN {total['NN']:.3g}, DL {total['DL']:.3g}",
                total_ise=total, coordinates_where_dl_smallest=smallest)
    return out


def summary(result: dict) -> dict:
    """JSON-ready summary: configuration, per-run metrics per coordinate, findings."""
    cfg = result["config"]
    runs = []
    for r in result["runs"]:
        runs.append({
            "label": r["label"], "controller": r["controller"], "mismatch": r["mismatch"],
            "diverged": r["diverged"],
            "diverged_at_s": r["diverged_at_s"] if r["diverged"] else None,
            "metrics": {
                k: dict(zip(COORDINATES, np.asarray(r[k]).tolist()))
                for k in ("ise", "iae", "max_abs_error", "rms_effort")
            },
            "wall_s_batch": r["wall_s_batch"],
        })
    return {
        "scenario": "joint task, Sec. 3.4.2, (3.85)",
        "config": {"duration_s": cfg.n_steps * cfg.dt, "dt_s": cfg.dt,
                   "sample_rate_hz": 1.0 / (cfg.decimation * cfg.dt),
                   "controllers": list(cfg.controllers), "dtype": result["dtype"],
                   "backend": result["backend"], "gains_file": cfg.gains_file},
        "units": {"ise": "m^2 s or rad^2 s", "iae": "m s or rad s", "max_abs_error": "m or rad",
                  "rms_effort": "N or N m"},
        "runs": runs,
        "findings": result["findings"],
    }
