"""The bench model identified from a hardware log: ``jaxuvms identify bench``.

Data: the two files a ``jaxuvms hardware`` run writes (``jaxuvms.hardware.loop``), real or
emulated: ``samples.csv`` (one row per cycle ``k``: its start ``t_s`` on the loop's clock, its
length ``cycle_s``, the measured ``pos_j`` rad, ``vel_j`` rad/s, ``load_j``, the written
``goal_counts_j`` and ``torque_limit_counts_j``, ``stale_j``) and ``summary.json`` (the mode
and rate, each servo's start-up goal ``initial_positions`` and ``moving_speed``, the ISE).

Replay (output error, multiple shooting). The logged commands are replayed through
``bench_arm.bench_step`` in ticks of ``TICK_S`` = 1 ms (the AX-12A's control period, and the
virtual servo's) ending at ``tick_phase + k TICK_S`` on the loop's clock (``make_replay``),
with the cycle's timing as the loop makes it: in cycle
``k`` the four READs go out one after another and take equal time, so joint ``j`` (0-based)
is read at ``t_s + j cycle_s / 4`` and sees the state of the last tick ended by then; the
SYNC_WRITE goes out when the READs are done, so cycle ``k``'s goals and torque limits drive
the ticks ending after ``t_s + cycle_s``. Before the first write the servos hold the start-up
registers (goal = the start-up position, torque limit 1023, the moving speed read at
start-up). The log is cut into segments of ``segment_cycles`` cycles (``SEGMENT_CYCLES`` by
default; None: one segment, the whole log); each starts at the tick of its first cycle's
start from that cycle's measured positions and speeds and predicts its next cycles.

The tick phase. A log does not say where the servo's 1 ms control ticks lie on the loop's
clock (the emulator's start where its first packet arrives; a real servo's anywhere), and
where a joint's speed changes fast (entering its compliance slope after a step) a fraction
of a millisecond moves the speed it reports by several noise std. So ``fit_bench`` fits at
phase 0, replays the log at the fitted numbers at each phase of ``TICK_PHASES`` (0, 0.1, ...,
0.9 ms; the replay's shapes do not change, so no new compilation), takes the one with the
least residual and fits again there from the numbers so far.

Residuals, each divided by its measurement's quantisation noise (``noise_std``: a uniform
rounding error of one register unit has the standard deviation ``unit / sqrt(12)``): position
(one count, 0.2933 deg), and with ``channels`` also speed (one 0.111 rpm unit) and load
(1/1023 of full output). A sample whose READ failed (``stale``) is left out.

Derivatives: the simulated positions and speeds are compared unquantised (``measure`` would
round them, a step function of the parameters whose derivative is zero or undefined): the one
smooth surrogate. Everything else is ``bench_step`` as the emulator runs it: the servo's dead
band and punch (piecewise linear in the parameters) and the arm's Coulomb friction, an implicit
stick-slip step (``bench_arm.stick_slip_velocity``: a joint friction holds is exactly at rest,
a sliding one feels exactly ``f_s``), differentiated as the linear solve of each substep's
stick-slip pattern with the pattern held: the step's own derivative, exact wherever no
substep's pattern changes (the replay is a continuous, piecewise smooth function of the
parameters). (The explicit step it replaced, ``f_s tanh(dq / 0.01)`` linearised at the old
speed, chattered on a held light joint, +-0.3 rad/s at a standstill, a limit cycle whose
sensitivities grew e-fold every ~7 ticks; the fit then needed a wider tanh than the emulator's,
and the rotor inertia, which set the chatter's amplitude, absorbed the mismatch: +1..+56 %.)

Excitation: the loop's Chapter 5 trajectory is a slow quintic (the arm creeps at ~0.1 rad/s
for its first seconds, held by friction); ``jaxuvms hardware --excitation steps``
(``hardware.loop.step_reference``) steps every goal by up to 60 deg every 0.5 s, so a log has
the servo at full speed (back EMF and viscous friction), on its compliance slope, and stuck in
its friction band, at many poses (gravity).

Parameters: each named ``BenchParams`` field (``FITTABLE``, per joint: 4 numbers) enters as
``x = x_ref exp(theta)`` (positive; ``theta`` 0 at ``x_ref``, the start value, or
``ZERO_START[name]`` where the start value is 0, which a log scale cannot start from), within
``bench_arm.validate``'s ranges; every other field is held at the start file's value. The
unknowns the log cannot determine (``fit.least_squares``'s rule: relative standard deviation
above ``MAX_RELATIVE_STD``; e.g. link 1's mass, on the vertical axis of joint 1, moves
nothing) are held at their start values and the rest fitted again from the solution so far,
until none is flagged; they are reported as held, without an interval.

Uncertainty. The residuals are not white: each segment starts from rounded measurements (an
error in the variables that every later cycle of the segment carries). So the covariance is
the delete-one-segment jackknife (``fit.least_squares`` with ``blocks`` =
``segment_blocks``: segments are independent replays), intervals with t at (segments - 1)
degrees of freedom (one segment, the whole log: the Gauss-Newton covariance, ``s`` from the
residuals); a fitted number whose jackknife
relative std exceeds ``MAX_RELATIVE_STD`` is reported *not determined* (fitted, kept in the
file, not to be trusted). A fitted residual RMS above ``MODEL_ERROR_RMS`` noise std
(``model_error``) says the model does not explain the log to its noise: then the errors are
biases that the intervals, which measure the scatter between segments, do not cover.

What a steps log determines (measured: the round trip of README, "Identification": ``jaxuvms
identify bench --log STEPS --held-out PID`` on 6 s of ``jaxuvms hardware --emulate --bench
TRUTH --mode open --excitation steps``, TRUTH the non-default bench of
tests/identify/test_identify_bench.py, PID 3 s of ``--mode pid`` on the Chapter 5 trajectory,
fitted from the seed; AMD EPYC Zen 3, 2 cores, load 10): the static friction (within 1.7 % of
the truth), the compliance slope (0.9 %) and the viscous friction (4.9 %) of every joint,
and the masses of links 2-4 (1.6 %), through the gravity torque at the poses the steps
visit; the fitted model ran the held-out PID loop to within 0.9 % of its measured ISE per
joint. Never link 1's mass (its centre of mass on joint 1's vertical axis: no torque, a zero
column, held). The tick phase came out 0.3 ms (residual sum of squares 1835 against 2228 at
phase 0); residual RMS 1.31 noise std (no model error); the jackknife's 95 % intervals covered
17 of the 19 truths (missed: static friction and compliance slope of joint 3, -1.7 % and
-0.9 % at 0.7 % and 0.3 % std).

The rotors' reflected inertia. The back-EMF damping (0.24 N m s/rad) makes a joint's
mechanical time constant ``J / B`` about 1 ms against a 62.5 ms cycle, yet the inertia is
seen: a joint slewing at speed ``v`` lags a massless one by ``(J / B) v`` (the truth's
2e-4 kg m^2: 0.8 ms, one count at the 6.2 rad/s no-load speed). In the round trip above the
four rotor inertias came back +18, -14, -32 and -2 % (rotors 2 and 3 with jackknife relative
std 0.40 and 0.38: reported not determined; 1 and 4 at 0.20 and 0.21), where with the
explicit friction step in the emulator and a wider tanh in the fit they came back
+1..+56 %, biased by the chatter. Held at the seed's 0 the other numbers absorb it (last
measured with that step: viscous friction up to 27 % off, link 2's mass 34 %): it must be
fitted, as a nuisance at least.

Held-out check (``predict_ise``): the fitted model runs the held-out log's loop
(``hardware.loop.run_loop``: the same compensator, rate, duration and start) on the emulated
arm with the fitted numbers (``run_emulated``) at the held-out log's timing (``usb_latency``);
its ISE per joint (5.21) is compared with the logged one (the held-out log's own reference,
``excitation``). This module uses ``hardware.loop``
for the log's format and the loop itself, and ``hardware.arm_plant`` for the emulated arm.
"""

from __future__ import annotations

import functools
import json
import math
import tempfile
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control.bench import bench_reference
from jaxuvms.dynamics import bench_arm
from jaxuvms.dynamics.bench_arm import N_JOINTS, BenchParams, BenchState, ServoInput
from jaxuvms.hardware import loop as hw_loop
from jaxuvms.hardware.arm_plant import emulated_arm_bus
from jaxuvms.studies import progress
from jaxuvms.studies.identification.fit import Fit, compiled, least_squares

TICK_S = 1e-3  # s, the replay's step (the AX-12A's control period)
MIN_CYCLES = 8  # a log with fewer rows is refused
CHANNELS = ("position", "velocity", "load")
# One register unit in SI (position rad, speed rad/s, load fraction); noise = unit / sqrt(12).
UNIT = {"position": bench_arm.RAD_PER_COUNT, "velocity": bench_arm.RAD_S_PER_SPEED_UNIT,
        "load": 1.0 / bench_arm.MAGNITUDE_MAX}
# Fields that may be fitted, and the start of those whose start value is 0 (log scale; the
# rotor's 1e-4 kg m^2 is the order of the links' own inertia about joints 2-4, a start only).
FITTABLE = ("static_friction", "viscous_friction", "compliance_slope", "compliance_margin",
            "punch", "rotor_inertia", "link_mass", "speed_loop_gain")
ZERO_START = {"static_friction": 0.01, "viscous_friction": 1e-3, "compliance_margin": 0.5,
              "punch": 1.0, "rotor_inertia": 1e-4, "speed_loop_gain": 1.0}
# Fitted by default (module doc).
DEFAULT_FIT = ("static_friction", "viscous_friction", "compliance_slope", "rotor_inertia",
               "link_mass")
SEGMENT_CYCLES = 8  # cycles per replayed segment (multiple shooting), by default
TICK_PHASES = tuple(k * 1e-4 for k in range(10))  # s, the tick phases fit_bench tries
MAX_RELATIVE_STD = 0.25  # relative std above which a number is held (GN) or not determined
MODEL_ERROR_RMS = 1.5  # noise units: a fitted residual RMS above it is model error (module doc)
_UPPER = {"compliance_margin": 255.0, "compliance_slope": 254.0, "punch": 1023.0}


class LogError(ValueError):
    """A log that cannot be fitted: ``where`` (file and column or entry) and what is wrong."""

    def __init__(self, where: str, reason: str):
        self.where, self.reason = where, reason
        super().__init__(f"{where}: {reason}")


class BenchLog(NamedTuple):
    """One hardware run, as the replay needs it (host arrays, ``n`` cycles, joint order).

    ``t`` (n,) s cycle starts; ``cycle`` (n,) s cycle lengths; ``position`` (n, 4) rad,
    ``velocity`` (n, 4) rad/s, ``load`` (n, 4) fraction (None when the run read no load);
    ``goal_counts``, ``torque_counts`` (n, 4) the registers written; ``stale`` (n, 4) bool;
    ``reference`` (n, 4) rad; ``initial_counts`` (4,), ``moving_speed`` (4,) start-up
    registers; ``mode``, ``rate_hz``, ``duration_s``; ``ise`` (4,) rad^2 s the loop's (5.21);
    ``return_delay`` (4,) Return Delay Time registers (2 us units); ``excitation`` the
    reference the loop followed (``hardware.loop.EXCITATIONS``; logs written before the option
    existed followed the ``trajectory``); ``source`` the folder.
    """

    t: np.ndarray
    cycle: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    load: np.ndarray | None
    goal_counts: np.ndarray
    torque_counts: np.ndarray
    stale: np.ndarray
    reference: np.ndarray
    initial_counts: np.ndarray
    moving_speed: np.ndarray
    mode: str
    rate_hz: float
    duration_s: float
    ise: np.ndarray
    return_delay: np.ndarray
    excitation: str
    source: str


def read_log(folder) -> BenchLog:
    """The log in ``folder`` (``samples.csv`` and ``summary.json`` of ``jaxuvms hardware``).

    Raises ``LogError`` naming the file and the column or entry at fault: a missing file or
    column, a non-finite entry, fewer than ``MIN_CYCLES`` rows, a summary without the run's
    configuration or start-up registers.
    """
    folder = Path(folder)
    csv_path, summary_path = folder / hw_loop.CSV_NAME, folder / hw_loop.SUMMARY_NAME
    for path in (csv_path, summary_path):
        if not path.is_file():
            raise LogError(str(path), "missing (a `jaxuvms hardware` run writes it)")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LogError(str(summary_path), f"not valid JSON: {exc}") from None

    def entry(*keys):
        value = summary
        for key in keys:
            if not isinstance(value, dict) or key not in value:
                raise LogError(str(summary_path), f"{'.'.join(keys)}: missing")
            value = value[key]
        return value

    config, servos = entry("config"), entry("servos")
    if servos is None:
        raise LogError(str(summary_path), "servos: null (the run stopped before start-up)")
    read_load = bool(entry("config", "read_load"))
    try:
        data = hw_loop.load_samples(csv_path)
    except ValueError as exc:
        raise LogError(str(csv_path), f"not a table of numbers: {exc}") from None
    needed = ["t_s", "cycle_s"] + [f"{name}_{j}" for name in
                                   ("ref_pos", "pos", "vel", "goal_counts",
                                    "torque_limit_counts", "stale")
                                   + (("load",) if read_load else ())
                                   for j in range(1, N_JOINTS + 1)]
    for name in needed:
        if name not in data:
            raise LogError(str(csv_path), f"column {name}: missing")
        bad = np.flatnonzero(~np.isfinite(data[name]))
        if bad.size:
            raise LogError(str(csv_path), f"column {name}: not finite in row {bad[0] + 1}")
    n = data["t_s"].size
    if n < MIN_CYCLES:
        raise LogError(str(csv_path), f"{n} cycles; need at least {MIN_CYCLES}")

    def joints(name):
        return np.stack([data[f"{name}_{j}"] for j in range(1, N_JOINTS + 1)], axis=1)

    def numbers(*keys, shape=(N_JOINTS,)):
        value = np.asarray(entry(*keys), dtype=float)
        if value.shape != shape or not np.all(np.isfinite(value)):
            raise LogError(str(summary_path), f"{'.'.join(keys)}: expected {shape} finite "
                                              f"numbers, got {entry(*keys)!r}")
        return value

    excitation = str(config.get("excitation", "trajectory"))
    if excitation not in hw_loop.EXCITATIONS:
        raise LogError(str(summary_path), f"config.excitation: {excitation!r} is unknown; "
                                          f"allowed {', '.join(hw_loop.EXCITATIONS)}")
    if not np.all(np.diff(data["t_s"]) > 0):
        raise LogError(str(csv_path), "column t_s: cycle starts must increase")
    return BenchLog(
        t=data["t_s"], cycle=data["cycle_s"], position=joints("pos"), velocity=joints("vel"),
        load=joints("load") if read_load else None, goal_counts=joints("goal_counts"),
        torque_counts=joints("torque_limit_counts"), stale=joints("stale") > 0,
        reference=joints("ref_pos"), initial_counts=numbers("servos", "initial_positions"),
        moving_speed=numbers("servos", "moving_speed"), mode=str(config.get("mode")),
        rate_hz=float(numbers("config", "rate_hz", shape=())),
        duration_s=float(numbers("config", "duration_s", shape=())),
        ise=numbers("ise"), return_delay=numbers("servos", "return_delay_time"),
        excitation=excitation, source=str(folder))


# --- the replay ---------------------------------------------------------------------------------


class Replay(NamedTuple):
    """A log cut into ``S`` segments of ``L`` cycles, as arrays for the jitted replay.

    ``goal`` (C, 4) rad and ``torque_limit`` (C, 4) fraction: row 0 the start-up registers,
    row ``k + 1`` cycle ``k``'s write; ``moving_speed`` (4,) rad/s; ``command`` (S, T) int the
    row in force during each of a segment's ``T`` ticks; ``q0``, ``dq0`` (S, 4) each segment's
    start (the measurements of its first cycle); ``sample_tick`` (S, L, 4) int the segment's
    state (0 = its start, ``i`` after its tick ``i``) each READ of its next ``L`` cycles sees;
    ``cycle`` (S, L) int those cycles (-1: padding); ``measured`` (channels, S, L, 4) in SI;
    ``weight`` (channels, S, L, 4) 1 / noise, 0 for stale samples and padding.
    """

    goal: jax.Array
    torque_limit: jax.Array
    moving_speed: jax.Array
    command: jax.Array
    q0: jax.Array
    dq0: jax.Array
    sample_tick: jax.Array
    cycle: jax.Array
    measured: jax.Array
    weight: jax.Array


def noise_std(channel: str) -> float:
    """The channel's measurement noise in SI: one register unit's rounding, ``unit /
    sqrt(12)``."""
    return UNIT[channel] / math.sqrt(12.0)


def read_times(log: BenchLog) -> np.ndarray:
    """(n, 4) s: when each joint's READ of each cycle is answered (module doc)."""
    return log.t[:, None] + np.arange(N_JOINTS)[None, :] * log.cycle[:, None] / N_JOINTS


def make_replay(log: BenchLog, channels=("position", "velocity"), segment_cycles=None,
                dtype=None, tick_phase: float = 0.0) -> Replay:
    """The replay arrays of ``log`` for the residual channels ``channels`` (``CHANNELS``), in
    segments of ``segment_cycles`` cycles (None: one segment, the whole log from its start),
    the servo's 1 ms ticks ending at ``tick_phase + k TICK_S`` s on the loop's clock (``tick_phase``
    in [0, TICK_S); module doc). The arrays' shapes do not depend on ``tick_phase``."""
    if not 0.0 <= tick_phase < TICK_S:
        raise ValueError(f"tick_phase: must be in [0, {TICK_S}) s, got {tick_phase}")
    unknown = [c for c in channels if c not in CHANNELS]
    if unknown or not channels:
        raise ValueError(f"channels: must be one or more of {', '.join(CHANNELS)}, "
                         f"got {list(channels)}")
    if "load" in channels and log.load is None:
        raise LogError(log.source, "channel load: the run read no load (read_load false)")
    n = log.t.size
    length = n - 1 if segment_cycles is None else int(segment_cycles)
    if not 1 <= length <= n - 1:
        raise ValueError(f"segment_cycles: must be in [1, {n - 1}] for a log of {n} cycles, "
                         f"got {segment_cycles}")
    dt = jnp.dtype(jax.dtypes.canonicalize_dtype(jnp.float64 if dtype is None else dtype))
    reads, writes = read_times(log), log.t + log.cycle
    firsts = np.arange(0, n - 1, length)  # each segment's first cycle
    cycles = firsts[:, None] + 1 + np.arange(length)[None, :]
    cycle = np.where(cycles < n, cycles, -1)
    start_tick = np.floor((log.t[firsts] - tick_phase) / TICK_S + 1e-9).astype(np.int64)
    sample_abs = np.floor((reads[np.maximum(cycle, 0)] - tick_phase) / TICK_S
                          + 1e-9).astype(np.int64)
    sample_tick = np.where(cycle[..., None] >= 0, sample_abs - start_tick[:, None, None], 0)
    # Ticks to simulate: a bound that holds at every phase (so the shapes do not change).
    span = np.where(cycle[..., None] >= 0,
                    reads[np.maximum(cycle, 0)] - log.t[firsts][:, None, None], 0.0)
    n_ticks = int(np.floor(span.max() / TICK_S + 1e-9)) + 1
    tick_end = (start_tick[:, None] + np.arange(n_ticks)[None, :] + 1) * TICK_S + tick_phase
    # A tick is driven by the writes made before it ends (row 0: none yet).
    command = np.searchsorted(writes, tick_end - 1e-12, side="left")
    goal = bench_arm.counts_to_rad(np.vstack([log.initial_counts, log.goal_counts]))
    torque = np.vstack([np.full(N_JOINTS, hw_loop.TORQUE_LIMIT_MAX), log.torque_counts])
    series = {"position": log.position, "velocity": log.velocity, "load": log.load}
    measured = np.stack([series[c][np.maximum(cycle, 0)] for c in channels])
    noise = np.array([noise_std(c) for c in channels])
    used = (cycle[..., None] >= 0) & ~log.stale[np.maximum(cycle, 0)]
    weight = np.where(used[None], 1.0 / noise[:, None, None, None], 0.0)
    f = lambda x: jnp.asarray(x, dt)  # noqa: E731
    return Replay(goal=f(goal), torque_limit=f(torque / bench_arm.MAGNITUDE_MAX),
                  moving_speed=f(log.moving_speed * bench_arm.RAD_S_PER_SPEED_UNIT),
                  command=jnp.asarray(command, jnp.int32), q0=f(log.position[firsts]),
                  dq0=f(log.velocity[firsts]), sample_tick=jnp.asarray(sample_tick, jnp.int32),
                  cycle=jnp.asarray(cycle, jnp.int32), measured=f(measured), weight=f(weight))


def segment_blocks(replay: Replay) -> np.ndarray:
    """(m,) int: the segment of each entry of ``residual_function``'s residual (its order
    (channels, S, L, 4)), the blocks of the jackknife covariance (module doc)."""
    channels, segments, length, joints = replay.measured.shape
    return np.broadcast_to(np.arange(segments)[None, :, None, None],
                           (channels, segments, length, joints)).ravel()


def simulate(params: BenchParams, replay: Replay, with_load: bool = True):
    """The replay (module doc): ``(q, dq, load)`` each (S, T + 1, 4), every segment at its
    start and after each of its ticks (the load of the start is 0; load = the servo's duty;
    ``with_load`` False: ``load`` is None and not computed)."""

    def segment(q0, dq0, rows):
        def tick(state, row):
            servo = ServoInput(replay.goal[row], replay.torque_limit[row], replay.moving_speed)
            new = bench_arm.bench_step(params, state, servo, TICK_S)
            if not with_load:
                return new, (new.q, new.dq)
            duty = bench_arm.servo_duty(params, new, bench_arm.servo_registers(servo))
            return new, (new.q, new.dq, duty)

        _, path = jax.lax.scan(tick, BenchState(q0, dq0), rows)
        first = lambda x0, xs: jnp.concatenate([x0[None], xs])  # noqa: E731
        starts = (q0, dq0, jnp.zeros_like(q0))
        return tuple(first(x0, xs) for x0, xs in zip(starts, path))

    out = jax.vmap(segment)(replay.q0, replay.dq0, replay.command)
    return out if with_load else (*out, None)


def sampled(params: BenchParams, replay: Replay, channels):
    """(channels, S, L, 4): the simulated channels at each READ (unquantised: the surrogate)."""
    q, dq, load = simulate(params, replay, with_load="load" in channels)
    series = {"position": q, "velocity": dq, "load": load}
    seg = jnp.arange(replay.q0.shape[0])[:, None, None]
    joint = jnp.arange(N_JOINTS)[None, None, :]
    return jnp.stack([series[c][seg, replay.sample_tick, joint] for c in channels])


# --- the parameterisation -----------------------------------------------------------------------


class Unknown(NamedTuple):
    """One fitted number: ``field`` (a ``FITTABLE`` field), ``joint`` (0-based) and
    ``reference`` (the value at ``theta = 0``: ``x = reference exp(theta)``)."""

    field: str
    joint: int
    reference: float

    @property
    def name(self) -> str:
        return f"{self.field}[{self.joint + 1}]"


def check_fields(fields) -> tuple:
    """``fields`` as a tuple if each is ``FITTABLE`` and none repeats; ValueError naming the
    bad one otherwise."""
    fields = tuple(fields)
    bad = [f for f in fields if f not in FITTABLE]
    if bad or len(set(fields)) != len(fields) or not fields:
        raise ValueError(f"unknown or repeated parameter {bad[0] if bad else list(fields)!r}; "
                         f"allowed: {', '.join(FITTABLE)}")
    return fields


def unknowns(start: BenchParams, fields) -> tuple:
    """The unknowns of fitting ``fields`` (``FITTABLE``, each per joint) from ``start``."""
    out = []
    for name in check_fields(fields):
        values = np.asarray(getattr(start, name), dtype=float)
        out += [Unknown(name, j, float(v) if v > 0 else ZERO_START[name])
                for j, v in enumerate(values)]
    return tuple(out)


def bounds(items) -> tuple[np.ndarray, np.ndarray]:
    """``theta``'s box: within ``bench_arm.validate``'s range of each field, and a factor
    1e6 either way of the reference (log scale)."""
    lo = np.full(len(items), math.log(1e-6))
    hi = np.array([math.log(min(_UPPER.get(u.field, np.inf) / u.reference, 1e6))
                   for u in items])
    return lo, hi


def apply(start: BenchParams, items, theta, reference=None) -> BenchParams:
    """``start`` with the unknowns ``items`` (``Unknown``, or ``(field, joint)`` pairs with
    ``reference`` given) at ``theta``: ``x = reference exp(theta)``, ``reference`` (p,) (default
    the items' own) (traceable, ``reference`` too)."""
    reference = references(start, items) if reference is None else reference
    fields = {}
    for i, (field, joint, *_) in enumerate(items):
        base = fields.get(field, getattr(start, field))
        fields[field] = base.at[joint].set(reference[i] * jnp.exp(theta[i]))
    return start.replace(**fields)


def places(items) -> tuple:
    """The ``(field, joint)`` of each unknown: what ``residual_function`` is keyed on."""
    return tuple((u.field, u.joint) for u in items)


def references(start: BenchParams, items):
    """(p,) the unknowns' references, an array of ``start``'s dtype (``residual_function``'s
    argument)."""
    return jnp.asarray([u.reference for u in items], start.link_mass.dtype)


@functools.lru_cache(maxsize=None)
def residual_function(where: tuple, channels: tuple):
    """The weighted residual ``r(theta, reference, start, replay)`` of the unknowns at
    ``where`` (``places``) with their references as an argument (one function per places and
    channels, so ``fit.least_squares`` compiles it once for every start and every log of the
    same shape; ``synthetic_log`` runs the same program)."""

    def residual(theta, reference, start, replay):
        simulated = sampled(apply(start, where, theta, reference), replay, channels)
        return ((simulated - replay.measured) * replay.weight).ravel()

    return residual


# --- the fit ------------------------------------------------------------------------------------


class BenchFit(NamedTuple):
    """``fit_bench``'s result: ``params`` the fitted ``BenchParams`` (held ones at the start's
    values); ``fit`` the last ``Fit`` (over the identified unknowns); ``held`` names of the
    unknowns the log cannot determine (held at the start); ``start_rms`` the weighted residual
    RMS at the start of the first stage (noise units; the fitted one is
    ``fit.residual_rms``);
    ``channels``; ``replay`` the log's segmented ``Replay``; ``segment_cycles``;
    ``tick_phase`` s, the servo ticks' phase the replay used (module doc)."""

    params: BenchParams
    fit: Fit
    held: tuple
    start_rms: float
    channels: tuple
    replay: Replay
    segment_cycles: int | None
    tick_phase: float


def fit_bench(log: BenchLog, start: BenchParams, fields=DEFAULT_FIT,
              channels=("position", "velocity"), *, segment_cycles=SEGMENT_CYCLES,
              max_evaluations: int = 40, max_relative_std: float = MAX_RELATIVE_STD,
              tick_phase: float | None = None, log_progress: bool = True) -> BenchFit:
    """Fit ``fields`` of ``start`` to ``log`` (module doc); the rest held at ``start``.

    Unknowns the fit flags as unidentifiable are held at their start values and the others
    fitted again from their values so far, until none is flagged; ``max_evaluations`` each.
    ``tick_phase`` None: the fit runs at phase 0, then the phase of ``TICK_PHASES`` whose
    replay at the fitted numbers leaves the least residual is taken and, if not 0, the fit
    runs again there from its numbers so far (module doc); a number: that phase only.
    """
    channels = tuple(channels)
    dtype = start.link_mass.dtype
    phase = 0.0 if tick_phase is None else float(tick_phase)
    replay = make_replay(log, channels, segment_cycles, dtype, phase)
    items = unknowns(start, fields)
    # The jackknife needs two segments at least; one (the whole log) has Gauss-Newton's.
    blocks = segment_blocks(replay) if replay.q0.shape[0] > 1 else None
    held: list[str] = []
    start_cost: list[float] = []
    theta = np.zeros(len(items))  # the start file's values (ZERO_START for its zeros)

    def run(items, theta, replay, label):
        lo, hi = bounds(items)
        with progress.phase(label, total=max_evaluations, unit="evaluations",
                            enabled=log_progress) as bar:
            def seen(n, cost):
                if not start_cost:
                    start_cost.append(cost)
                bar.update(1, f"cost {cost:.4g}")

            return least_squares(residual_function(places(items), channels),
                                 np.clip(theta, lo, hi), names=[u.name for u in items],
                                 args=(references(start, items), start, replay),
                                 lower=lo, upper=hi, scale=np.ones(len(items)),
                                 max_evaluations=max_evaluations,
                                 max_relative_std=max_relative_std, callback=seen,
                                 blocks=blocks)

    stages = ["fit"] + (["fit at the best tick phase"] if tick_phase is None else [])
    for stage in stages:
        if stage != "fit":  # choose the phase at the numbers so far (same shapes: no compile)
            cost = {}
            program = compiled(residual_function(places(items), channels))  # the fit's
            for candidate in TICK_PHASES:
                trial = make_replay(log, channels, segment_cycles, dtype, candidate)
                r = np.asarray(program(theta, references(start, items), start, trial)[0])
                cost[candidate] = float(r @ r)
            best = min(cost, key=cost.get)
            progress.note(f"identify bench: tick phase {best * 1e3:.1f} ms (residual "
                          f"{cost[best]:.4g} against {cost[0.0]:.4g} at 0)",
                          enabled=log_progress)
            if best == phase:
                break
            phase, replay = best, make_replay(log, channels, segment_cycles, dtype, best)
        while True:
            label = f"identify bench: {stage}" + (f", {len(held)} held" if held else "")
            fit = run(items, theta, replay, label)
            theta = fit.theta
            if not fit.unidentifiable:
                break
            held += fit.unidentifiable
            progress.note(f"identify bench: not determined by the log (relative std > "
                          f"{max_relative_std}), held at the start values: "
                          f"{', '.join(fit.unidentifiable)}", enabled=log_progress)
            keep = [i for i, u in enumerate(items) if u.name not in fit.unidentifiable]
            items, theta = tuple(items[i] for i in keep), theta[keep]
            if not items:
                raise LogError(log.source, f"the log determines none of {', '.join(fields)}")
    params = bench_arm.validate(apply(start, items, jnp.asarray(fit.theta)))
    return BenchFit(params, fit, tuple(held), math.sqrt(2.0 * start_cost[0] / fit.n_residuals),
                    channels, replay, segment_cycles, phase)


@jax.jit
def _sampled_all(params, replay):
    return sampled(params, replay, CHANNELS)


def model_outputs(params: BenchParams, log: BenchLog, segment_cycles=None,
                  tick_phase: float = 0.0) -> dict:
    """Channel -> (n, 4) the model's channels at the READs of cycles 1..n-1 (row 0: the
    measured start) when ``log``'s commands are replayed in ``segment_cycles`` segments
    (None: the whole log from its start) at ``tick_phase`` (``make_replay``), SI,
    unquantised; the load is the servo's duty."""
    replay = make_replay(log, CHANNELS if log.load is not None else CHANNELS[:2],
                         segment_cycles, params.link_mass.dtype, tick_phase)
    out = np.asarray(_sampled_all(params, replay))
    cycle = np.asarray(replay.cycle)
    used = cycle >= 0
    series = {"position": log.position, "velocity": log.velocity, "load": log.load}
    result = {}
    for i, c in enumerate(CHANNELS):
        if series[c] is None:
            continue
        values = np.array(series[c], dtype=float)
        values[cycle[used]] = out[i][used]
        result[c] = values
    return result


def synthetic_log(truth: BenchParams, seconds: float, fields=DEFAULT_FIT,
                  channels=("position", "velocity"), *, rate_hz: float = 16.0,
                  cycle_s: float = 6.88e-3) -> BenchLog:
    """A ``BenchLog`` of the open loop on the steps excitation (``hardware.loop.step_reference``,
    from the Chapter 5 start, torque limit 1023, no moving speed; ``seconds`` at ``rate_hz``,
    each cycle ``cycle_s`` long: by default 6.88 ms, in which ``usb_latency`` reads
    1.02 ms at Return Delay Time 250) whose measurements are the replay's through ``truth`` (one segment from the
    start, at tick phase 0), rounded to the servo's registers; no load. The replay is the
    program that fits ``fields`` on ``channels`` from one segment (``residual_function`` at
    the references of ``truth``), so ``fit_bench(log, start, fields, channels,
    segment_cycles=None, tick_phase=0.0)`` on it compiles nothing more: a round trip on data
    the model explains exactly but for the rounding."""
    n = round(seconds * rate_hz)
    if n < MIN_CYCLES:
        raise ValueError(f"seconds: must give at least {MIN_CYCLES} cycles at {rate_hz} Hz, "
                         f"got {seconds}")
    dtype = truth.link_mass.dtype
    ref = hw_loop.step_reference(n, rate_hz, np.float64)
    start = np.asarray(bench_reference(0, rate_hz).position, dtype=float)
    zeros = np.zeros((n, N_JOINTS))
    log = BenchLog(
        t=np.arange(n) / rate_hz, cycle=np.full(n, cycle_s), position=zeros + start,
        velocity=zeros, load=None, goal_counts=np.asarray(bench_arm.rad_to_counts(ref.position)),
        torque_counts=zeros + hw_loop.TORQUE_LIMIT_MAX, stale=zeros > 0,
        reference=ref.position, initial_counts=np.asarray(bench_arm.rad_to_counts(start)),
        moving_speed=np.zeros(N_JOINTS), mode="open", rate_hz=float(rate_hz),
        duration_s=n / rate_hz, ise=np.zeros(N_JOINTS), return_delay=np.full(N_JOINTS, 250.0),
        excitation="steps", source="synthetic")
    channels = tuple(channels)
    replay = make_replay(log, channels, None, dtype)  # refuses a channel but position, speed
    replay = replay._replace(measured=jnp.zeros_like(replay.measured),
                             weight=jnp.ones_like(replay.weight))
    items = unknowns(truth, fields)
    program = compiled(residual_function(places(items), channels))
    simulated = np.asarray(program(np.zeros(len(items)), references(truth, items), truth,
                                   replay)[0]).reshape(replay.measured.shape)
    cycle = np.asarray(replay.cycle)[0]
    rounding = {"position": bench_arm.quantise_position, "velocity": bench_arm.quantise_speed}
    series = {}
    for i, c in enumerate(channels):
        values = np.array(getattr(log, c), dtype=float)
        values[cycle] = simulated[i, 0]
        series[c] = np.asarray(rounding[c](values))
    return log._replace(**series)


def fitted_values(bench_fit: BenchFit) -> dict:
    """Name -> value, standard deviation, relative standard deviation and 95 % interval (SI;
    from the log-scale fit's jackknife covariance: ``x exp(+-half)``, ``std = x std(theta)``)
    and ``determined`` (relative std at most ``MAX_RELATIVE_STD``) of each identified
    unknown."""
    fit = bench_fit.fit
    out = {}
    for name, std, (lo, hi), theta in zip(fit.names, fit.std, fit.interval, fit.theta):
        field, joint = name.split("[")[0], int(name.split("[")[1][:-1]) - 1
        value = float(np.asarray(getattr(bench_fit.params, field))[joint])
        with np.errstate(over="ignore"):  # an interval too wide for a float is infinite
            ends = value * np.exp(np.array([lo - theta, hi - theta]))
        out[name] = {"value": value, "std": value * float(std), "relative_std": float(std),
                     "interval": [float(ends[0]), float(ends[1])],
                     "determined": bool(std <= MAX_RELATIVE_STD)}
    return out


def model_error(bench_fit: BenchFit) -> bool:
    """Whether the fitted model leaves more than noise in the log: residual RMS above
    ``MODEL_ERROR_RMS`` noise std (then the intervals measure the data's scatter, not the
    model's bias; module doc)."""
    return bench_fit.fit.residual_rms > MODEL_ERROR_RMS


# --- the held-out check -------------------------------------------------------------------------


def usb_latency(log: BenchLog, baudrate: float = 1_000_000) -> float:
    """s: the USB latency that makes one emulated READ (request, 20 us turnaround, Return
    Delay Time, status with load, 10 bits a byte at ``baudrate``) take the median logged
    ``cycle_s / 4``; at least 0."""
    wire = hw_loop.cycle_bytes("open", log.load is not None) - 20  # the reads' bytes (4 reads)
    per_read = wire / N_JOINTS * 10.0 / baudrate + 20e-6 + 2e-6 * float(np.median(log.return_delay))
    return max(0.0, float(np.median(log.cycle)) / N_JOINTS - per_read)


def run_emulated(params: BenchParams, q0, config, out, usb_latency_s: float = 0.0) -> dict:
    """``hardware.loop.run_loop`` with ``config`` on ``arm_plant.emulated_arm_bus(params, q0,
    usb_latency_s=...)`` (its servos powered on with the compliance registers nearest
    ``params``'), logging into ``out``; its summary (``RuntimeError`` unless completed)."""
    bus, port = emulated_arm_bus(params, np.asarray(q0), usb_latency_s=usb_latency_s)
    controller = hw_loop.jitted_compensator(config.mode, config.rate_hz)
    summary = hw_loop.run_loop(bus, config, out, controller=controller, clock=port.clock,
                               sleep=port.advance)
    if summary["stop_reason"] != "completed":
        raise RuntimeError(f"the emulated run stopped: {summary['stop_reason']}: "
                           f"{summary['fault']}")
    return summary


def predict_ise(params: BenchParams, log: BenchLog, q0=None) -> np.ndarray:
    """(4,) rad^2 s: the ISE (5.21) of ``log``'s loop (mode, rate, duration, excitation) run on the
    emulated arm with ``params`` (``run_emulated``), from ``q0`` (default the log's first
    measured position) at the log's timing (``usb_latency``)."""
    q0 = log.position[0] if q0 is None else q0
    config = hw_loop.LoopConfig(mode=log.mode, rate_hz=log.rate_hz, duration_s=log.duration_s,
                                read_load=log.load is not None, excitation=log.excitation)
    with tempfile.TemporaryDirectory() as out:
        summary = run_emulated(params, q0, config, out, usb_latency(log))
    return np.asarray(summary["ise"])
