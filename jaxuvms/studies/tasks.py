"""The Chapter 4 tasks: triangle tracking (Sec. 4.2.4) and the force task (Sec. 4.3.3), measured.

Triangle task: start ``zeta = [0,0,0,0,0,0, 0, 90 deg, -30 deg]`` at rest; the end-effector
follows a quintic per 10 s side through the triangle of ``references.TRIANGLE_TASK_WAYPOINTS``
(30 s). Three mappings of the same task-space law run it (``control.task_space``): ``TS``
(adopted), ``TS_PRINTED`` (the printed ``tau_0 = -k_xi M xi``) and ``TS_JT`` (plain
``tau = J^T F``, Fig. 4.2's unstable case).

Force task: start at (4.40), approach the plane z = -0.8 m in 10 s, then hold 200 N with the
hybrid law ``control.force.FC`` on the compliant plane of ``dynamics.contact``.

Plant and nominal model. Chapter 4 states no model error ("the structure parameters of the
UVMS and the hydrodynamic parameters are the same as in Table 3.1 and 3.2", Sec. 4.2.4) and its
stability analysis assumes an exact ``M``, ``H``; the headline runs are therefore ``matched``
(nominal model = plant, still water). Every controller also runs, in the same vmapped call, with
the ``default`` mismatch of the joint task (``control.mismatch``: nominal model's added mass and
damping low, masses high, an unknown 0.2 m/s current), reported beside it.

Both tasks run through the registry ``jaxuvms.scenarios.TASKS`` (the same runs the sweeps and
tuning use); the force task's metrics are its four error entries (end-effector x, y, z during
the approach, normal force error ``200 N - f_n`` after it, ``scenarios.force_task_error``).

The criteria of issue 4 are fixed here, before any run, and evaluated on the sampled
trajectories (``assess``); nothing is tuned to make them hold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import nominal_model, scenario_plant
from jaxuvms.control.force import FC
from jaxuvms.control.references import FORCE_TASK_APPROACH, FORCE_TASK_FORCE, FORCE_TASK_PLANE_Z
from jaxuvms.control.task_space import TS, TS_JT, TS_PRINTED
from jaxuvms.dynamics import DEFAULT_DT, State
from jaxuvms.studies.constants import COORDINATES
from jaxuvms.studies.sampled import SampledRun, sampled_span
from jaxuvms.studies.scenarios import TASKS

TRIANGLE_CONTROLLERS = {"TS": TS, "TS_PRINTED": TS_PRINTED, "TS_JT": TS_JT}
TASK_MISMATCHES = ("matched", "default")  # headline first
HEADLINE = "matched"
TRIANGLE_DURATION = 30.0  # s, three 10 s sides

# Criteria (issue 4, "What it must show"), fixed before the runs.
EE_ERROR_BOUND = 5e-3  # m, max |e| after the first second
EE_ERROR_FROM = 1.0  # s
REST_SPEED = 1e-3  # m/s and rad/s: every entry of xi at the end of the run
VEHICLE_SMALL = 0.05  # m and rad: "small linear and angular displacement" (Sec. 4.2.4)
JOINT_SPEED_BOUNDED = 1.0  # rad/s
DRIFT_FACTOR = 10.0  # plain J^T: a joint-space excursion this many times the adopted law's
DRIFT_MIN = 0.05  # m or rad, and at least this large
FORCE_BAND = 0.02  # relative, 200 N +- 2%
FORCE_HOLD = 5.0  # s within the band at the end of the run
TANGENT_HOLD = 5e-3  # m, tangential deviation after contact
FORCE_MIN_DURATION = FORCE_TASK_APPROACH + FORCE_HOLD  # s: approach, then the hold to judge
# numbers stored per sample and run (t, zeta, xi, x_d, x, tau, f_contact), on the device and
# on the host
TASK_SAMPLE_VALUES = 2 * 37


@dataclass(frozen=True)
class TasksConfig(SampledRun):
    duration: float = TRIANGLE_DURATION  # s, each task (force task: 10 s approach + hold)
    # s; the text runs both tasks at 1 kHz. Bounded by 2 ms: the force loop's fast pole
    # (about 48 1/s with the printed gains) and the plane's force, held over each step, need it.
    dt: float = DEFAULT_DT
    sample_rate: float = 100.0  # Hz of the stored trajectories
    mismatches: tuple = TASK_MISMATCHES

    DT_MAX = 0.002  # s

    @property
    def n_runs(self) -> int:
        """Runs of both tasks: every triangle mapping and the force law, per mismatch."""
        return (len(TRIANGLE_CONTROLLERS) + 1) * len(self.mismatches)

    def validate(self):
        self._check_sampling()
        unknown = [m for m in self.mismatches if m not in TASK_MISMATCHES]
        if unknown or not self.mismatches or len(set(self.mismatches)) != len(self.mismatches):
            raise ValueError(f"mismatches: must be distinct entries of {TASK_MISMATCHES}, got "
                             f"{self.mismatches}")
        return self


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def _models(mismatches, dtype):
    plants = [scenario_plant(m, dtype) for m in mismatches]
    return _stack(plants), _stack([nominal_model(p, m) for p, m in zip(plants, mismatches)])


def _host_runs(res, task, label, mismatches, wall, dt):
    res = jax.device_get(res)
    runs = []
    for i, mismatch in enumerate(mismatches):
        run = {
            "task": task, "label": label, "mismatch": mismatch,
            "t": np.asarray(res.t[i]), "zeta": np.asarray(res.zeta[i]),
            "xi": np.asarray(res.xi[i]), "x_d": np.asarray(res.zeta_d[i]),
            "x": np.asarray(res.y[i]), "tau": np.asarray(res.tau[i]),
            "final_xi": np.asarray(res.final.xi[i]),
            "ise": np.asarray(res.metrics.ise[i]), "iae": np.asarray(res.metrics.iae[i]),
            "max_abs_error": np.asarray(res.metrics.max_abs_error[i]),
            "rms_effort": np.asarray(res.metrics.rms_effort[i]),
            "diverged": bool(res.diverged[i]),
            "diverged_at_s": float(res.diverged_step[i]) * dt,
            "wall_s_batch": wall,
        }
        if res.f_contact is not None:
            run["f_contact"] = np.asarray(res.f_contact[i])
            run["in_contact_final"] = bool(np.asarray(res.final_controller.in_contact[i]) > 0.5)
        runs.append(run)
    return runs


def run_triangle_mapping(label: str, config: TasksConfig, dtype=jnp.float64) -> list:
    """The triangle task for one mapping (``TRIANGLE_CONTROLLERS[label]``), vmapped over
    ``config.mismatches``."""
    controller = TRIANGLE_CONTROLLERS[label]
    dt = jnp.asarray(config.dt, dtype)
    state0 = State(TASKS["triangle"].initial_zeta(dtype), jnp.zeros(9, dtype))
    plants, nominals = _models(config.mismatches, dtype)
    params = controller.default_params(dtype)
    start = time.perf_counter()
    res = jax.vmap(lambda n, p: TASKS["triangle"].run(
        controller, params, n, p, state0, config.n_steps, dt,
        decimation=config.decimation))(nominals, plants)
    return _host_runs(res, "triangle", label, config.mismatches,
                      time.perf_counter() - start, config.dt)


def run_triangle_task(config: TasksConfig, dtype=jnp.float64) -> list:
    """Every mapping on the triangle task (``run_triangle_mapping``)."""
    return [r for label in TRIANGLE_CONTROLLERS
            for r in run_triangle_mapping(label, config, dtype)]


def run_force_task(config: TasksConfig, dtype=jnp.float64) -> list:
    """The hybrid force law on the compliant plane, vmapped over ``config.mismatches``."""
    dt = jnp.asarray(config.dt, dtype)
    state0 = State(TASKS["force"].initial_zeta(dtype), jnp.zeros(9, dtype))
    plants, nominals = _models(config.mismatches, dtype)
    params = FC.default_params(dtype)
    start = time.perf_counter()
    res = jax.vmap(lambda n, p: TASKS["force"].run(
        FC, params, n, p, state0, config.n_steps, dt,
        decimation=config.decimation))(nominals, plants)
    return _host_runs(res, "force", "FC", config.mismatches, time.perf_counter() - start,
                      config.dt)


def run_tasks(config: TasksConfig = TasksConfig(), dtype=jnp.float64) -> dict:
    """Both tasks, their metrics and the assessment of issue 4's criteria (host results)."""
    config.validate()
    return tasks_result(config, run_triangle_task(config, dtype) + run_force_task(config, dtype),
                        dtype)


def tasks_result(config: TasksConfig, runs: list, dtype) -> dict:
    """``run_tasks``' result from the runs of both tasks (triangle mappings, then force): the
    assessment measured on them."""
    return {"config": config, "dtype": jnp.dtype(dtype).name, "runs": runs,
            "assessment": {m: assess(runs, m) for m in config.mismatches},
            "backend": jax.default_backend()}


def find_run(runs, task, label, mismatch):
    for r in runs:
        if r["task"] == task and r["label"] == label and r["mismatch"] == mismatch:
            return r
    return None


def ee_error_stats(run, t_from=EE_ERROR_FROM):
    """Max and RMS of the end-effector error for ``t >= t_from``: per axis and of the norm (m)."""
    m = run["t"] >= t_from
    e = run["x_d"][m] - run["x"][m]
    if not np.any(m):
        return None
    norm = np.linalg.norm(e, axis=1)
    return {"max_norm_m": float(norm.max()), "rms_norm_m": float(np.sqrt(np.mean(norm**2))),
            "max_abs_m": np.abs(e).max(axis=0).tolist(),
            "rms_m": np.sqrt(np.mean(e**2, axis=0)).tolist()}


def excursions(run):
    """Max |zeta - zeta(0)| per coordinate and max |xi| per entry over the run."""
    z = run["zeta"]
    return np.abs(z - z[0]).max(axis=0), np.abs(run["xi"]).max(axis=0)


def force_stats(run, f_d=FORCE_TASK_FORCE, band=FORCE_BAND):
    """Contact time, peak, settling (last entry into the band for good), loss of contact."""
    t, f = run["t"], run["f_contact"][:, 2]
    touching = f > 0.0
    if not touching.any():
        return {"contact_detected": False}
    i0 = int(np.argmax(touching))
    after = slice(i0, None)
    outside = np.abs(f - f_d) > band * f_d
    outside[:i0] = True
    last_out = int(np.nonzero(outside)[0][-1]) if outside.any() else -1
    settled = last_out + 1 < len(t)
    t_settle = float(t[last_out + 1]) if settled else None
    x_c = run["x"][i0, :2]
    tangent = run["x"][after, :2] - run["x_d"][after, :2]
    return {
        "contact_detected": bool(run.get("in_contact_final", True)),
        "t_contact_s": float(t[i0]),
        "peak_force_N": float(f[after].max()),
        "overshoot": float(f[after].max() / f_d - 1.0),
        "t_settle_s": t_settle,
        "settle_after_contact_s": None if t_settle is None else t_settle - float(t[i0]),
        "in_band_for_s": 0.0 if t_settle is None else float(t[-1] - t_settle + (t[1] - t[0])),
        "final_force_N": float(f[-1]),
        "final_force_error": float(f[-1] / f_d - 1.0),
        "contact_lost_after_touch": bool(np.any(~touching[after])),
        "max_tangential_deviation_m": float(np.abs(tangent).max()),
        "max_tangential_drift_from_contact_point_m": float(
            np.abs(run["x"][after, :2] - x_c).max()),
        "final_depth_m": float(FORCE_TASK_PLANE_Z - run["x"][-1, 2]),
    }


def assess(runs: list, mismatch: str = HEADLINE) -> list:
    """The criteria of issue 4 on the runs with ``mismatch``; each one says what it measured.

    1. Triangle, TS: max |e| (norm) for t >= 1 s below 5 mm (max and RMS reported).
    2. Triangle, TS: at rest at the end, every entry of xi below 1e-3 (m/s, rad/s).
    3. Triangle, TS: redundant coordinates bounded: not flagged, vehicle within 5 cm / 0.05 rad of
       its start ("small linear and angular displacement", Sec. 4.2.4), joint speeds < 1 rad/s.
    4. Plain J^T: the end-effector still tracks (max |e| after 1 s < 5 mm) while some
       joint-space coordinate drifts: its excursion is at least 10x the adopted law's and at
       least 0.05 (m or rad); roll reported on its own (the text's example).
    5. Force task: contact detected; the normal force enters 200 N +- 2% for good and stays
       there for at least the last 5 s; the tangential position stays within 5 mm of the
       reference after contact; every entry of xi below 1e-3 at the end.

    A criterion the run is too short for has ``met`` None and says the length it needs: the
    triangle's rest at the end needs the whole triangle (30 s), the force's settling and rest
    the approach and the hold (15 s).
    """
    out = []

    def item(key, text, ok, evidence, **numbers):
        out.append({"key": key, "criterion": text, "met": ok, "evidence": evidence,
                    "numbers": numbers})

    def not_assessed(key, text, needs, t):
        item(key, text, None, f"not assessed: needs a run of >= {needs:g} s, this one covers "
             f"{sampled_span(t):g} s")

    ts = find_run(runs, "triangle", "TS", mismatch)
    jt = find_run(runs, "triangle", "TS_JT", mismatch)
    pr = find_run(runs, "triangle", "TS_PRINTED", mismatch)
    if ts is not None:
        err = ee_error_stats(ts)
        if err is None or ts["t"][-1] < EE_ERROR_FROM:
            item("triangle_ee_error", "EE error after 1 s < 5 mm", None, "run shorter than 1 s")
        else:
            item("triangle_ee_error", "EE error after 1 s < 5 mm",
                 (not ts["diverged"]) and err["max_norm_m"] < EE_ERROR_BOUND,
                 f"max |e| {err['max_norm_m'] * 1e3:.4g} mm, RMS {err['rms_norm_m'] * 1e3:.4g} mm"
                 " for t >= 1 s", **err)
        final = np.abs(ts["final_xi"])
        if sampled_span(ts["t"]) < TRIANGLE_DURATION:
            not_assessed("triangle_at_rest", "vehicle and joint velocities ~ 0 at the end",
                         TRIANGLE_DURATION, ts["t"])
        else:
            item("triangle_at_rest", "vehicle and joint velocities ~ 0 at the end",
                 bool(final.max() < REST_SPEED),
                 f"final max |xi|: vehicle linear {final[:3].max():.2e} m/s, angular "
                 f"{final[3:6].max():.2e} rad/s, joints {final[6:].max():.2e} rad/s "
                 f"(bound {REST_SPEED:g})", final_abs_xi=final.tolist())
        exc, speed = excursions(ts)
        ok = (not ts["diverged"]) and exc[:3].max() < VEHICLE_SMALL \
            and exc[3:6].max() < VEHICLE_SMALL and speed[6:].max() < JOINT_SPEED_BOUNDED
        item("triangle_bounded", "redundant coordinates stay bounded", bool(ok),
             f"max vehicle excursion {exc[:3].max() * 1e3:.3g} mm, {exc[3:6].max():.3g} rad; "
             f"max joint speed {speed[6:].max():.3g} rad/s; joint excursion "
             f"{', '.join(f'{v:.3g}' for v in exc[6:])} rad",
             excursion=exc.tolist(), max_abs_xi=speed.tolist())
    if ts is not None and jt is not None:
        err = ee_error_stats(jt)
        exc_ts, _ = excursions(ts)
        exc_jt, speed_jt = excursions(jt)
        ratio = exc_jt / np.maximum(exc_ts, 1e-12)
        drifting = (ratio >= DRIFT_FACTOR) & (exc_jt >= DRIFT_MIN)
        worst = int(np.argmax(np.where(exc_jt >= DRIFT_MIN, ratio, 0.0)))
        tracks = err is not None and err["max_norm_m"] < EE_ERROR_BOUND
        item("plain_jt_contrast", "plain J^T: EE tracks while a joint-space coordinate drifts",
             bool(tracks and drifting.any() and not jt["diverged"]),
             (f"TS_JT max |e| after 1 s {err['max_norm_m'] * 1e3:.4g} mm" if err else "short run")
             + f"; roll excursion {exc_jt[3]:.3g} rad vs {exc_ts[3]:.3g} rad (adopted); "
             f"largest drift {COORDINATES[worst]} {exc_jt[worst]:.3g} (x{ratio[worst]:.3g}); max joint "
             f"speed {speed_jt[6:].max():.3g} rad/s" + ("; the run diverged at "
                                                         f"{jt['diverged_at_s']:.2f} s"
                                                         if jt["diverged"] else ""),
             ee_error=err, excursion_plain=exc_jt.tolist(), excursion_adopted=exc_ts.tolist(),
             drifting=[COORDINATES[j] for j in np.nonzero(drifting)[0]])
    if pr is not None:
        exc_pr, speed_pr = excursions(pr)
        err = ee_error_stats(pr)
        item("printed_tau0", "printed tau_0 = -k_xi M xi (reported, no criterion)", None,
             (f"max |e| after 1 s {err['max_norm_m'] * 1e3:.4g} mm; " if err else "")
             + f"vehicle heave {pr['zeta'][-1, 2] - pr['zeta'][0, 2]:+.3g} m, roll "
             f"excursion {exc_pr[3]:.3g} rad, joint excursion "
             f"{', '.join(f'{v:.3g}' for v in exc_pr[6:])} rad at the end",
             ee_error=err, excursion=exc_pr.tolist(), max_abs_xi=speed_pr.tolist())
    fc = find_run(runs, "force", "FC", mismatch)
    if fc is not None:
        fs = force_stats(fc)
        if not fs["contact_detected"]:
            span = fc["t"][-1]
            item("force_contact", "contact detected", None if span < FORCE_TASK_APPROACH else
                 False, f"no contact within {span:g} s", **fs)
        else:
            item("force_contact", "contact detected", True,
                 f"first contact at {fs['t_contact_s']:.2f} s"
                 + ("; contact lost at some sample after" if fs["contact_lost_after_touch"]
                    else "; never lost"), **fs)
            stays = fs["in_band_for_s"] >= FORCE_HOLD - 1e-9
            if sampled_span(fc["t"]) < FORCE_MIN_DURATION:
                not_assessed("force_settles", "normal force settles to 200 N +- 2% and stays",
                             FORCE_MIN_DURATION, fc["t"])
            else:
                item("force_settles", "normal force settles to 200 N +- 2% and stays",
                     bool(stays),
                     (f"in the band from {fs['t_settle_s']:.2f} s "
                      f"({fs['settle_after_contact_s']:.2f} s after contact) to the end "
                      f"({fs['in_band_for_s']:.2f} s)"
                      if fs["t_settle_s"] is not None else "never settles in the band")
                     + f"; peak {fs['peak_force_N']:.1f} N ({fs['overshoot'] * 100:+.1f}%), "
                     f"final {fs['final_force_N']:.2f} N", **fs)
            item("force_tangent_holds", "tangential position holds after contact",
                 bool(fs["max_tangential_deviation_m"] < TANGENT_HOLD),
                 f"max tangential deviation from the reference after contact "
                 f"{fs['max_tangential_deviation_m'] * 1e3:.3g} mm", **fs)
            final = np.abs(fc["final_xi"])
            if sampled_span(fc["t"]) < FORCE_MIN_DURATION:
                not_assessed("force_at_rest", "system at rest at the end", FORCE_MIN_DURATION,
                             fc["t"])
            else:
                item("force_at_rest", "system at rest at the end",
                     bool(final.max() < REST_SPEED),
                     f"final max |xi| {final.max():.2e} (bound {REST_SPEED:g})",
                     final_abs_xi=final.tolist())
    return out


def summary(result: dict) -> dict:
    """JSON-ready summary: configuration, per-run metrics, the assessment."""
    cfg = result["config"]
    runs = []
    for r in result["runs"]:
        entry = {
            "task": r["task"], "label": r["label"], "mismatch": r["mismatch"],
            "diverged": r["diverged"], "diverged_at_s": r["diverged_at_s"] if r["diverged"]
            else None,
            "metrics": {k: dict(zip(TASKS[r["task"]].coordinates, np.asarray(r[k]).tolist()))
                        for k in ("ise", "iae", "max_abs_error")},
            "rms_effort": np.asarray(r["rms_effort"]).tolist(),
            "ee_error_after_1s": ee_error_stats(r),
            "excursion": excursions(r)[0].tolist(),
            "max_abs_xi": excursions(r)[1].tolist(),
            "final_abs_xi": np.abs(r["final_xi"]).tolist(),
            "wall_s_batch": r["wall_s_batch"],
        }
        if "f_contact" in r:
            entry["force"] = force_stats(r)
        runs.append(entry)
    return {
        "config": {"duration_s": cfg.duration, "dt_s": cfg.dt, "sample_rate_hz": cfg.sample_rate,
                   "n_steps": cfg.n_steps, "mismatches": list(cfg.mismatches),
                   "headline": HEADLINE, "dtype": result["dtype"], "backend": result["backend"]},
        "runs": runs,
        "assessment": result["assessment"],
    }
