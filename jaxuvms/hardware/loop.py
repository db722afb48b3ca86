"""The real-time hardware loop of Chapter 5: the bench compensators on four AX-12A servos.

Per cycle (Appendix A, made cheaper as ``reference/dynamixel.md`` §3.2 recommends): one READ
of position + speed (+ load) at address 36 per servo, the jitted compensator step
(``compensator(mode).step`` of :mod:`jaxuvms.control.bench`, the function the simulated bench
runs), and one broadcast SYNC_WRITE of the goal positions -- with moving speed and torque
limit (addresses 30-35) in torque mode, where the command is the 0/1023 direction trick of
Sec. 5.5.3. That is 5 packets per cycle against the 16 round trips of Appendix A, whose
4 ms USB latency each set the dissertation's 16 Hz.

Scheduling: cycle ``k`` is due at ``t0 + k / rate`` on a monotonic clock (an absolute
schedule, so lateness never accumulates into drift). A cycle that ends after the next one is
due counts as an overrun and the next cycle starts at once; samples stay sample-indexed
(reference and compensator advance one sample per cycle, as the discrete laws (5.8)-(5.15)
are written), and each row logs how late its cycle started. Moving Speed is left as found
(factory 0 = no limit, what the simulated bench assumes) and re-sent unchanged in torque mode.

Safety (``reference/dynamixel.md`` §5), in order:

* before torque enable: every servo must be an AX-12A in joint mode without error bits; its
  CW/CCW Angle Limits (6, 8) are read and intersected with the configured software range; the
  arm must lie inside that range; Goal Position is set to Present Position and Torque Limit to
  1023, and both are read back, then torque is enabled;
* joint limits before every write: goals are CLIPPED into the allowed range (counted and
  flagged per row; the torque-mode goals 0/1023 become the range's ends, which keeps their
  direction), and a measured position more than ``overtravel_rad`` outside the range STOPS
  the run;
* faults stop the run: any error bit in a status (the bus raises at once), a non-finite
  command, more than ``max_failed_cycles`` consecutive cycles in which a READ still failed
  after the bus's retries (timeout, malformed status, or our instruction arriving corrupted;
  such a servo's last sample is held and flagged ``stale``), the port itself failing
  (:class:`~jaxuvms.hardware.bus.PortError`: unplugged, closed), or the sample log failing to
  write (a full disk);
* Ctrl-C (a stop flag checked between transactions, never an exception inside serial I/O;
  the CLI installs the handler, and a stop during the inter-cycle sleep acts at its end; a
  stop set before start-up, e.g. while compiling, never sets up the servos),
  KeyboardInterrupt and any exception end the same way: broadcast torque off (twice), read
  Torque Enable back from each servo and report it per servo as confirmed or NOT confirmed
  with the reason (a status with error bits still confirms it: an overloaded servo answers),
  close the CSV (flushed every cycle; after a failed write it is cut after its last complete
  row, so every sample logged before the fault stays readable) and write ``summary.json``
  (whole or not at all; a summary left from an earlier run is removed at the start). Torque
  Limit is written only at start-up in the position modes, so an alarm shutdown is never
  silently re-armed; in torque mode it is written every cycle, but a status carrying the
  alarm's error bit stops the run before the next write.

Rate: a cycle puts :func:`cycle_bytes` on the wire (100 bytes in the position modes, 116 in
torque mode, with load), 10 bits a byte, so no rate above :func:`max_rate_hz` (1000 Hz and
862 Hz at 1 Mbps) can be kept even before USB latency and return delays, which lower the
rate that holds much further (benchmarks/hardware_loop.md: ~51-57 Hz at 4 ms latency).

ISE (5.21) on the hardware is ``sum_k e_k^2 / rate`` per joint over the logged cycles, with
``e_k = p_d,k - p_k`` (5.8) on the measured (quantised) positions, the same definition as
the simulated bench.

Over 500 lines as one module on purpose: setup, the fixed-rate cycle, fault handling and the
torque-off shutdown share the loop's state and its ordering guarantees (goal = present before
torque on, limits before every write, torque off read back on every exit path); split, those
guarantees would be spread over modules that each hold part of them.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import threading
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control.bench import VARIANTS
from jaxuvms.control.bench import (MODES, BenchCommand, BenchMeasurement, BenchReference,
                                   bench_reference, compensator)
from jaxuvms.hardware import control_table as ct
from jaxuvms.hardware.bus import STATE_ADDRESS, PortError, ServoBus, ServoReading, TorqueOff
from jaxuvms.hardware.protocol import (MAX_ID, DynamixelError, ErrorFlag, Packet, ProtocolError,
                                       ServoError, ServoTimeoutError, ValueRangeError,
                                       build_read, build_sync_write)

log = logging.getLogger(__name__)

N_JOINTS = 4  # Table 5.1
FULL_RANGE_RAD = (ct.position_to_rad(0), ct.position_to_rad(ct.POSITION_MAX))
TORQUE_LIMIT_MAX = 1023
CSV_NAME = "samples.csv"
SUMMARY_NAME = "summary.json"
MAX_DURATION_S = 3600.0  # one hour; the reference table and the log grow with the cycles
BITS_PER_BYTE = 10  # start, 8 data bits, stop
# The reference a run follows: the Chapter 5 trajectory, or an identification excitation.
EXCITATIONS = ("trajectory", "steps")
STEP_DWELL_S = 0.5  # s each level of the steps excitation is held
STEP_AMPLITUDE_RAD = math.radians(30.0)  # its levels lie within this of the trajectory's start
STEP_SEED = 20  # its levels' draw (numpy default_rng): every steps run is the same


class LoopFault(DynamixelError):
    """A condition that stops the run (the reason is ``kind``)."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class LoopConfig:
    """What one run does. ``joint_range_rad`` is the software range per joint (rad, 0 rad =
    512 counts); the full 0..1023 count range by default."""

    mode: str = "nn"
    rate_hz: float = 16.0
    duration_s: float = 20.0
    servo_ids: tuple[int, ...] = (1, 2, 3, 4)
    joint_range_rad: tuple[tuple[float, float], ...] = (FULL_RANGE_RAD,) * N_JOINTS
    overtravel_rad: float = math.radians(5.0)
    max_failed_cycles: int = 3
    read_load: bool = True
    excitation: str = "trajectory"

    def validate(self) -> "LoopConfig":
        """Raise :class:`ValueRangeError` naming the option and its allowed range."""
        if self.mode not in MODES:
            raise ValueRangeError(f"mode = {self.mode!r} is unknown; allowed {', '.join(MODES)}")
        if self.excitation not in EXCITATIONS:
            raise ValueRangeError(f"excitation = {self.excitation!r} is unknown; allowed "
                                  f"{', '.join(EXCITATIONS)}")
        if not self.rate_hz > 0 or not math.isfinite(self.rate_hz):
            raise ValueRangeError(f"rate = {self.rate_hz} Hz is out of range; allowed > 0 Hz")
        if not 0 < self.duration_s <= MAX_DURATION_S:
            raise ValueRangeError(f"duration = {self.duration_s:g} s is out of range; "
                                  f"allowed (0, {MAX_DURATION_S:g}] s")
        if self.n_cycles < 1:
            raise ValueRangeError(f"duration = {self.duration_s} s at {self.rate_hz} Hz gives "
                                  f"no cycle; allowed >= 1 / rate = {1 / self.rate_hz:g} s")
        if len(self.servo_ids) != N_JOINTS:
            raise ValueRangeError(f"ids: need {N_JOINTS} servo IDs (joints 1-4 in order), got "
                                  f"{len(self.servo_ids)}")
        for servo_id in self.servo_ids:
            ct.check_range("ids: servo ID", servo_id, 0, MAX_ID)
        if len(set(self.servo_ids)) != N_JOINTS:
            raise ValueRangeError(f"ids: servo IDs must be distinct, got {list(self.servo_ids)}")
        if len(self.joint_range_rad) != N_JOINTS:
            raise ValueRangeError(f"joint range: need {N_JOINTS} (low, high) pairs, got "
                                  f"{len(self.joint_range_rad)}")
        lo_full, hi_full = FULL_RANGE_RAD
        for j, (lo, hi) in enumerate(self.joint_range_rad, 1):
            if not lo_full - 1e-9 <= lo < hi <= hi_full + 1e-9:
                raise ValueRangeError(
                    f"joint range of joint {j} = ({lo:.4f}, {hi:.4f}) rad is out of range; "
                    f"allowed low < high within {lo_full:.4f}..{hi_full:.4f} rad "
                    f"({math.degrees(lo_full):.2f}..{math.degrees(hi_full):.2f} deg)")
        if not self.overtravel_rad >= 0:
            raise ValueRangeError(f"overtravel = {self.overtravel_rad} rad is out of range; "
                                  f"allowed >= 0 rad")
        ct.check_range("max failed cycles", self.max_failed_cycles, 0, 10_000)
        return self

    @property
    def n_cycles(self) -> int:
        """Samples k = 0 .. n_cycles - 1 at ``rate_hz`` (the last sample at < ``duration_s``)."""
        return int(round(self.duration_s * self.rate_hz))


def _sync_items(mode: str) -> tuple[str, ...]:
    """The items of the loop's SYNC_WRITE (one contiguous block from Goal Position)."""
    return (("goal_position", "moving_speed", "torque_limit") if mode == "torque"
            else ("goal_position",))


def cycle_bytes(mode: str, read_load: bool = True) -> int:
    """Bytes on the wire in one cycle: per joint a READ at 36 and its status, then the
    SYNC_WRITE (4 x (8 + 12) + 20 = 100 in the position modes, 4 x 20 + 36 = 116 in torque
    mode, with load; 8 bytes fewer without)."""
    length = 6 if read_load else 4
    address, data = ct.encode_items(dict.fromkeys(_sync_items(mode), 0))
    read = len(build_read(1, STATE_ADDRESS, length)) + len(Packet(1, 0, bytes(length)).encode())
    return N_JOINTS * read + len(build_sync_write(address, {i: data for i in range(N_JOINTS)}))


def max_rate_hz(baudrate: float, mode: str, read_load: bool = True) -> float:
    """The rate at which one cycle's bytes alone fill the wire (10 bits a byte): no loop can
    run faster, whatever the adapter; USB latency and return delays come on top."""
    return baudrate / (BITS_PER_BYTE * cycle_bytes(mode, read_load))


# --- the compensator, jitted and warmed up -----------------------------------------------------


class JittedCompensator(NamedTuple):
    """``step(params, state, measurement, reference) -> (state, command)``: the compiled
    ``compensator(mode).step`` (see :class:`_FlatStep`), with its parameters and its initial
    state ``init(params)`` in the packed form ``step`` takes and returns."""

    name: str
    step: Callable
    params: object
    initial_state: object
    dtype: np.dtype


def _packing(tree, dtype):
    """``(pack, unpack)`` between pytrees shaped like ``tree`` and one flat ``dtype`` vector."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    shapes = [np.shape(leaf) for leaf in leaves]
    ends = np.cumsum([int(np.prod(shape)) for shape in shapes]).tolist()

    def pack(value):
        flat = [jnp.ravel(leaf) for leaf in treedef.flatten_up_to(value)]
        return jnp.concatenate(flat) if flat else jnp.zeros(0, dtype)

    def unpack(vector):
        starts = [0] + ends[:-1]
        return jax.tree_util.tree_unflatten(treedef, [
            vector[i:j].reshape(shape) for i, j, shape in zip(starts, ends, shapes)])

    return pack, unpack


class _FlatStep:
    """``law.step`` compiled ahead of time (``jit(...).lower(...).compile()``) on two vectors.

    Called from Python once per cycle, the cost of a jitted step is mostly the call itself:
    flattening the parameter and state pytrees (the parameters are chex dataclasses, flattened
    in Python), and then one buffer per argument leaf and per result (the torque law has 29
    leaves), each made from or turned into an array on every call. Here the parameters are
    packed once into one vector that stays on the device; the state (packed), measurement and
    reference travel as one host vector ``[state, position, velocity, ref_position,
    ref_velocity]``, and the new state, goal and torque limit come back as one vector, of which
    the state is what the next call takes. So a call makes one argument buffer and one result:
    benchmarks/hardware_loop.md, item 1. The packing and unpacking are slices and reshapes
    inside the compiled program, so the arithmetic and its results are those of
    ``jax.jit(law.step)`` bit for bit (tests/hardware/test_loop.py). The executable is fixed:
    inputs of another dtype (``casting="equiv"``) or shape raise instead of recompiling inside
    the loop.
    """

    def __init__(self, law, params, dtype):
        self._params, self._dtype = params, dtype
        state = law.init(params)
        self._pack_params, unpack_params = _packing(params, dtype)
        pack_state, unpack_state = _packing(state, dtype)
        n_state = self._n_state = int(np.size(pack_state(state)))

        def flat_step(params_vector, io_vector):
            signals = io_vector[n_state:].reshape(4, N_JOINTS)
            new_state, command = law.step(unpack_params(params_vector),
                                          unpack_state(io_vector[:n_state]),
                                          BenchMeasurement(signals[0], signals[1]),
                                          BenchReference(signals[2], signals[3]))
            return jnp.concatenate([pack_state(new_state), command.goal, command.torque_limit])

        self._packed_params = self._pack_params(params)
        self.initial_state = np.asarray(pack_state(state), dtype)
        self._compiled = jax.jit(flat_step).lower(
            self._packed_params, np.zeros(n_state + 4 * N_JOINTS, dtype)).compile()

    def __call__(self, params, state, measurement: BenchMeasurement,
                 reference: BenchReference):
        """One sample; ``params`` other than the compiled-with object are packed here."""
        packed = self._packed_params if params is self._params else self._pack_params(params)
        io_vector = np.concatenate((state, *measurement, *reference), dtype=self._dtype,
                                   casting="equiv")
        out = np.asarray(self._compiled(packed, io_vector))
        n = self._n_state
        return out[:n], BenchCommand(out[n:n + N_JOINTS], out[n + N_JOINTS:])


def jitted_compensator(mode: str, rate_hz: float = 16.0, params=None,
                       dtype=None) -> JittedCompensator:
    """Compile ``compensator(mode).step`` once on sample-shaped inputs (:class:`_FlatStep`)
    and warm it up.

    ``params`` default to the simulated bench's for ``rate_hz`` (``control.bench.VARIANTS``: the
    PID's and the torque law's sample period is ``1 / rate_hz``). ``dtype`` defaults to
    float64 when ``jax_enable_x64`` is on, float32 otherwise. The warm-up step's result is
    discarded: the run starts from ``init(params)``.
    """
    dtype = np.dtype(jax.dtypes.canonicalize_dtype(jnp.float64 if dtype is None else dtype))
    law = compensator(mode)
    params = VARIANTS[mode][1](rate_hz, dtype) if params is None else params
    step = _FlatStep(law, params, dtype)
    zeros = np.zeros(N_JOINTS, dtype)
    jax.block_until_ready(step(params, step.initial_state, BenchMeasurement(zeros, zeros),
                               BenchReference(zeros, zeros)))
    return JittedCompensator(law.name, step, params, step.initial_state, dtype)


REFERENCE_CHUNK = 256  # samples per compiled reference evaluation (one compile per rate)


@partial(jax.jit, static_argnums=1)
def _reference_chunk(first_k, rate_hz: float) -> BenchReference:
    return jax.vmap(lambda k: bench_reference(k, rate_hz))(first_k + jnp.arange(REFERENCE_CHUNK))


def step_reference(n_samples: int, rate_hz: float, dtype) -> BenchReference:
    """The ``steps`` excitation for samples k = 0 .. n_samples - 1, host arrays (n, 4): each
    joint's goal held for ``STEP_DWELL_S`` (rounded to whole samples, at least one) at levels
    drawn uniformly within ``STEP_AMPLITUDE_RAD`` of the trajectory's start (Sec. 5.5.1's
    q_s), independently per joint and level (seed ``STEP_SEED``), reference velocity 0.

    Made for identification: steps of every size up to twice the amplitude make the servo run
    at its speed limit (back EMF, viscous friction), approach the goal on its compliance slope
    and stick within its friction band, at poses over a 60 deg range per joint (gravity).
    """
    dwell = max(1, round(STEP_DWELL_S * rate_hz))
    start = np.asarray(bench_reference(0, rate_hz).position, dtype=float)
    draws = np.random.default_rng(STEP_SEED).uniform(
        -1.0, 1.0, (-(-n_samples // dwell), N_JOINTS))
    position = np.repeat(start + STEP_AMPLITUDE_RAD * draws, dwell, axis=0)[:n_samples]
    return BenchReference(position.astype(dtype), np.zeros_like(position, dtype=dtype))


def reference_table(n_samples: int, rate_hz: float, dtype,
                    excitation: str = "trajectory") -> BenchReference:
    """The reference of samples k = 0 .. n_samples - 1, as host arrays (n, 4), computed
    before the run so a cycle only indexes it: ``bench_reference(k, rate_hz)`` (the
    ``trajectory``), or ``step_reference`` (``steps``)."""
    if excitation == "steps":
        return step_reference(n_samples, rate_hz, dtype)
    chunks = [_reference_chunk(first, float(rate_hz))
              for first in range(0, n_samples, REFERENCE_CHUNK)]
    return BenchReference(*(np.concatenate([np.asarray(getattr(c, name), dtype) for c in chunks])
                            [:n_samples] for name in BenchReference._fields))


# --- servo set-up --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ServoSetup:
    """What start-up read from (and set on) each servo, in joint order; counts."""

    servo_ids: tuple[int, ...]
    angle_limits: tuple[tuple[int, int], ...]  # CW, CCW Angle Limit (6, 8)
    allowed: tuple[tuple[int, int], ...]  # angle limits within the software range
    overtravel_counts: int
    initial_positions: tuple[int, ...]
    moving_speed: tuple[int, ...]  # kept as found; re-sent in torque mode's 6-byte write
    return_delay_time: tuple[int, ...]
    status_return_level: tuple[int, ...]


def _software_counts(lo_rad: float, hi_rad: float) -> tuple[int, int]:
    lo = math.ceil(ct.ZERO_COUNTS + lo_rad / ct.RAD_PER_COUNT - 1e-9)
    hi = math.floor(ct.ZERO_COUNTS + hi_rad / ct.RAD_PER_COUNT + 1e-9)
    return max(lo, 0), min(hi, ct.POSITION_MAX)


def prepare_servos(bus: ServoBus, config: LoopConfig) -> ServoSetup:
    """Check each servo and enable torque safely (goal = present first); see the module doc.

    Uses only READs and broadcast SYNC_WRITEs, so it works at Status Return Level 1 or 2,
    and confirms every write by reading it back. Raises :class:`LoopFault` ("startup").
    """
    ids = config.servo_ids
    eeprom = []
    for servo_id in ids:
        model = bus.read_items(servo_id, "model_number")["model_number"]
        if model != ct.MODEL_NUMBER:
            raise LoopFault("startup", f"servo {servo_id} reports model number {model}, not an "
                                       f"AX-12A ({ct.MODEL_NUMBER})")
        eeprom.append(bus.read_items(servo_id, "return_delay_time", "cw_angle_limit",
                                     "ccw_angle_limit", "status_return_level"))
    limits, allowed = [], []
    for j, (servo_id, table) in enumerate(zip(ids, eeprom)):
        cw, ccw = table["cw_angle_limit"], table["ccw_angle_limit"]
        if cw == ccw == 0:
            raise LoopFault("startup", f"servo {servo_id} is in wheel mode (CW = CCW Angle "
                                       f"Limit = 0); the bench needs joint mode")
        lo, hi = _software_counts(*config.joint_range_rad[j])
        lo, hi = max(lo, cw), min(hi, ccw)
        if lo > hi:
            raise LoopFault("startup", f"joint {j + 1} (servo {servo_id}): software range "
                                       f"{config.joint_range_rad[j]} rad does not overlap its "
                                       f"angle limits {cw}..{ccw} counts")
        limits.append((cw, ccw))
        allowed.append((lo, hi))
    present = [bus.read_state(servo_id, load=False).position for servo_id in ids]
    for j, (servo_id, counts, (lo, hi)) in enumerate(zip(ids, present, allowed)):
        if not lo <= counts <= hi:
            raise LoopFault("startup", f"joint {j + 1} (servo {servo_id}) is at {counts} counts "
                                       f"({ct.position_to_deg(counts):.1f} deg), outside the "
                                       f"allowed {lo}..{hi} counts; move it into range first")
    bus.sync_write_items({i: {"goal_position": c} for i, c in zip(ids, present)})
    bus.sync_write_items({i: {"torque_limit": TORQUE_LIMIT_MAX} for i in ids})
    ram = []
    for servo_id, counts in zip(ids, present):  # one READ of 30-35 each
        back = bus.read_items(servo_id, "goal_position", "moving_speed", "torque_limit")
        if back["goal_position"] != counts or back["torque_limit"] != TORQUE_LIMIT_MAX:
            raise LoopFault("startup", f"servo {servo_id} did not take goal = present "
                                       f"({counts}) and torque limit {TORQUE_LIMIT_MAX}: reads "
                                       f"back {back}")
        ram.append(back)
    bus.sync_write_items({i: {"torque_enable": 1} for i in ids})
    for servo_id in ids:
        if bus.read_items(servo_id, "torque_enable")["torque_enable"] != 1:
            raise LoopFault("startup", f"servo {servo_id} did not enable torque")
    return ServoSetup(tuple(ids), tuple(limits), tuple(allowed),
                      math.ceil(config.overtravel_rad / ct.RAD_PER_COUNT), tuple(present),
                      tuple(r["moving_speed"] for r in ram),
                      tuple(t["return_delay_time"] for t in eeprom),
                      tuple(t["status_return_level"] for t in eeprom))


# --- one cycle's numbers -------------------------------------------------------------------------


def measurement_from_readings(readings: Sequence[ServoReading], dtype) -> BenchMeasurement:
    """Raw readings (joint order) -> rad and rad/s, 0 rad at 512 counts, CCW positive."""
    position = np.array([ct.position_to_rad(r.position) for r in readings], dtype)
    velocity = np.array([r.speed * ct.RAD_S_PER_SPEED_UNIT for r in readings], dtype)
    return BenchMeasurement(position, velocity)


def command_counts(goal_rad: np.ndarray, torque_fraction: np.ndarray,
                   allowed: Sequence[tuple[int, int]]) -> tuple[list[int], list[int], list[bool]]:
    """Compensator command -> (goal counts clipped to ``allowed``, torque limit counts,
    clipped flags). A non-finite command raises :class:`LoopFault` ("command")."""
    if not (np.all(np.isfinite(goal_rad)) and np.all(np.isfinite(torque_fraction))):
        raise LoopFault("command", f"non-finite command: goal {goal_rad.tolist()} rad, torque "
                                   f"limit {torque_fraction.tolist()}")
    goals, torques, clipped = [], [], []
    for goal, torque, (lo, hi) in zip(goal_rad, torque_fraction, allowed):
        raw = round(ct.ZERO_COUNTS + float(goal) / ct.RAD_PER_COUNT)
        counts = min(max(raw, lo), hi)
        goals.append(counts)
        clipped.append(counts != raw)
        torques.append(round(TORQUE_LIMIT_MAX * min(max(float(torque), 0.0), 1.0)))
    return goals, torques, clipped


def csv_columns(read_load: bool = True) -> list[str]:
    """The sample log's header; ``_j`` columns repeat for joints 1-4."""
    per_joint = ["ref_pos", "ref_vel", "counts", "pos", "vel"] + (["load"] if read_load else [])
    per_joint += ["err", "cmd_goal", "cmd_torque", "goal_counts", "torque_limit_counts",
                  "clipped", "stale"]
    head = ["k", "t_s", "late_s", "cycle_s", "step_us", "overrun"]
    tail = ["retries", "timeouts", "corrupt", "failures"]
    return head + [f"{name}_{j}" for name in per_joint for j in range(1, N_JOINTS + 1)] + tail


# --- the run ------------------------------------------------------------------------------------


@dataclass
class _Record:
    """Running totals of a run (the CSV holds every sample)."""

    cycles: int = 0
    overruns: int = 0
    clipped: list[int] = field(default_factory=lambda: [0] * N_JOINTS)
    stale: list[int] = field(default_factory=lambda: [0] * N_JOINTS)
    square_error_sum: list[float] = field(default_factory=lambda: [0.0] * N_JOINTS)
    late: list[float] = field(default_factory=list)
    cycle: list[float] = field(default_factory=list)
    step_us: list[float] = field(default_factory=list)
    loop_stats_start: dict[str, int] | None = None


class _Sample(NamedTuple):
    """What one cycle read, computed and wrote (joint order)."""

    measurement: BenchMeasurement
    reference: BenchReference
    goal_rad: np.ndarray  # the compensator's command, before the limits
    torque_fraction: np.ndarray
    goal_counts: list[int]  # written
    clipped: list[bool]
    stale: list[bool]
    step_us: float


class _Cycles:
    """The cycle loop of :func:`run_loop` (state shared between its steps)."""

    def __init__(self, bus: ServoBus, config: LoopConfig, controller: JittedCompensator,
                 refs: BenchReference, setup: ServoSetup, writer, csv_file, record: _Record,
                 stop: threading.Event):
        self.bus, self.config, self.controller, self.refs = bus, config, controller, refs
        self.setup, self.writer, self.csv_file, self.record = setup, writer, csv_file, record
        self.stop = stop
        self.state = controller.initial_state
        self.last = [ServoReading(i, c, 0, 0 if config.read_load else None)
                     for i, c in zip(setup.servo_ids, setup.initial_positions)]
        self.torque_counts = [TORQUE_LIMIT_MAX] * N_JOINTS
        self.failed_streak = 0

    def run(self, clock: Callable[[], float], sleep: Callable[[float], None]) -> None:
        period = 1.0 / self.config.rate_hz
        t0 = clock()
        for k in range(self.config.n_cycles):
            due = t0 + k * period
            now = clock()
            if now < due:
                sleep(due - now)
            start = clock()
            before = self.bus.stats.as_dict()
            sample = self.cycle(k)
            if sample is None:  # stop requested
                return
            end = clock()
            overrun = end > t0 + (k + 1) * period
            self.log(k, start - t0, start - due, end - start, overrun, sample, before)

    def read(self, k: int) -> list[bool] | None:
        """One READ per servo; a servo whose READ fails after the retries keeps its last
        sample (stale). None if a stop was requested."""
        stale = [False] * N_JOINTS
        for j, servo_id in enumerate(self.setup.servo_ids):
            if self.stop.is_set():
                return None
            try:
                self.last[j] = self.bus.read_state(servo_id, load=self.config.read_load)
            except (ServoTimeoutError, ProtocolError, ServoError) as exc:
                if isinstance(exc, ServoError) and exc.flags != ErrorFlag.CHECKSUM:
                    raise  # a condition of the servo, not of the line
                stale[j] = True
                log.warning("cycle %d: %s; holding the last sample", k, exc)
        self.failed_streak = self.failed_streak + 1 if any(stale) else 0
        if self.failed_streak > self.config.max_failed_cycles:
            raise LoopFault("communication", f"READs failed in {self.failed_streak} consecutive"
                                             f" cycles (budget {self.config.max_failed_cycles})"
                                             f", the last at cycle {k}")
        for j, reading in enumerate(self.last):
            lo, hi = self.setup.allowed[j]
            margin = self.setup.overtravel_counts
            if not lo - margin <= reading.position <= hi + margin:
                raise LoopFault("joint_limit", f"joint {j + 1} (servo {reading.servo_id}) "
                                               f"measured at {reading.position} counts, beyond "
                                               f"the allowed {lo}..{hi} counts by more than "
                                               f"{margin} counts")
        return stale

    def cycle(self, k: int) -> _Sample | None:
        """Read, step the compensator, check limits, write. None if a stop was requested."""
        stale = self.read(k)
        if stale is None:
            return None
        measurement = measurement_from_readings(self.last, self.controller.dtype)
        reference = BenchReference(self.refs.position[k], self.refs.velocity[k])
        tic = time.perf_counter()
        self.state, command = self.controller.step(self.controller.params, self.state,
                                                   measurement, reference)
        goal_rad, torque_fraction = np.asarray(command.goal), np.asarray(command.torque_limit)
        step_us = 1e6 * (time.perf_counter() - tic)
        goals, torques, clipped = command_counts(goal_rad, torque_fraction, self.setup.allowed)
        if self.stop.is_set():
            return None
        ids = self.setup.servo_ids
        if self.config.mode == "torque":
            self.torque_counts = torques
            self.bus.sync_write_items({i: {"goal_position": g, "moving_speed": s,
                                           "torque_limit": t} for i, g, s, t in
                                       zip(ids, goals, self.setup.moving_speed, torques)})
        else:
            self.bus.sync_write_items({i: {"goal_position": g} for i, g in zip(ids, goals)})
        return _Sample(measurement, reference, goal_rad, torque_fraction, goals, clipped, stale,
                       step_us)

    def log(self, k: int, t: float, late: float, duration: float, overrun: bool,
            sample: _Sample, before: dict[str, int]) -> None:
        """Append one CSV row (flushed) and update the running totals."""
        measurement, reference, goal_rad, torque_fraction, goals, clipped, stale, step_us = sample
        errors = [float(d) - float(m) for d, m in zip(reference.position, measurement.position)]
        after = self.bus.stats.as_dict()
        delta = {name: after[name] - before[name] for name in after}
        columns = [reference.position.tolist(), reference.velocity.tolist(),
                   [r.position for r in self.last], measurement.position.tolist(),
                   measurement.velocity.tolist()]
        if self.config.read_load:
            columns.append([r.load / ct.MAGNITUDE_MAX for r in self.last])
        columns += [errors, goal_rad.tolist(), torque_fraction.tolist(), goals,
                    self.torque_counts, [int(c) for c in clipped], [int(s) for s in stale]]
        row = [k, t, late, duration, step_us, int(overrun)]
        row += [value for values in columns for value in values]
        row += [delta["retries"], delta["timeouts"],
                delta["checksum_errors"] + delta["protocol_errors"], delta["failures"]]
        _append(self.writer, self.csv_file, row, f"sample {k}")
        rec = self.record
        rec.cycles += 1
        rec.overruns += int(overrun)
        rec.late.append(late)
        rec.cycle.append(duration)
        rec.step_us.append(step_us)
        for j in range(N_JOINTS):
            rec.square_error_sum[j] += errors[j] ** 2
            rec.clipped[j] += int(clipped[j])
            rec.stale[j] += int(stale[j])


def _append(writer, csv_file, row: list, what: str) -> None:
    """Write one CSV row and flush it; a failed write (full disk) stops the run."""
    try:
        writer.writerow(row)
        csv_file.flush()
    except OSError as exc:
        raise LoopFault("log_failure", f"cannot write {what} to {CSV_NAME}: "
                                       f"{exc.strerror or exc}") from exc


def _close_log(csv_file, path: Path, failed: bool) -> str | None:
    """Close the sample log; after a failed write cut it after its last complete row (which
    needs no free space). Returns what went wrong, or None."""
    error = None
    if csv_file is not None:
        try:
            csv_file.close()
        except OSError as exc:
            failed, error = True, f"closing {CSV_NAME}: {exc.strerror or exc}"
    if failed and path.is_file():  # not a device (/dev/full)
        try:
            with open(path, "rb+") as f:
                size = f.seek(0, os.SEEK_END)
                start = max(0, size - 65536)  # a row is ~1 kB
                f.seek(start)
                f.truncate(start + f.read().rfind(b"\n") + 1)
        except OSError as exc:
            error = f"cutting {CSV_NAME} after its last complete row: {exc.strerror or exc}"
    return error


def _write_summary(out: Path, summary: dict) -> str | None:
    """Write ``summary.json`` whole (a temporary file renamed) or not at all; why not, or
    None."""
    partial = out / (SUMMARY_NAME + ".partial")
    try:
        with open(partial, "w") as f:
            f.write(json.dumps(summary, indent=2) + "\n")
        os.replace(partial, out / SUMMARY_NAME)
    except OSError as exc:
        partial.unlink(missing_ok=True)
        return f"cannot write {SUMMARY_NAME}: {exc.strerror or exc}"
    return None


def run_loop(bus: ServoBus, config: LoopConfig, out_dir: Path | str, *,
             controller: JittedCompensator | None = None,
             clock: Callable[[], float] = time.monotonic,
             sleep: Callable[[float], None] = time.sleep,
             stop: threading.Event | None = None, extra: dict | None = None) -> dict:
    """Run the loop on ``bus``; write ``samples.csv`` and ``summary.json`` into ``out_dir``.

    ``controller`` defaults to ``jitted_compensator(config.mode, config.rate_hz)`` (compiled
    here, before the servos are touched). ``clock``/``sleep`` schedule the cycles
    (``VirtualPort.clock`` / ``VirtualPort.advance`` on a virtual bus). Setting ``stop`` ends
    the run after the current transaction (set before start-up, the servos are not set up).
    ``extra`` (JSON-ready entries, e.g. what simulated the servos) is written into the summary
    beside the loop's own entries. Returns the summary: faults (``stop_reason``: ``startup``, ``servo_error``,
    ``communication``, ``port_failure``, ``log_failure``, ``joint_limit``, ``command``), Ctrl-C
    (KeyboardInterrupt) and a stop request (``interrupted``) are reported in it, with
    ``torque_off`` (servo -> confirmed) and ``torque_off_detail`` (servo -> what was read
    back, or why not); any other exception is re-raised after the same shutdown. In the
    returned dict only, ``summary_error`` says why ``summary.json`` could not be written
    (None when it was) and ``log_error`` what failed in closing the log. The bus is left open
    (its owner closes it).
    """
    config.validate()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / SUMMARY_NAME).unlink(missing_ok=True)  # never mistaken for this run's
    stop = stop if stop is not None else threading.Event()
    tic = time.perf_counter()
    controller = (controller if controller is not None
                  else jitted_compensator(config.mode, config.rate_hz))
    refs = reference_table(config.n_cycles, config.rate_hz, controller.dtype,
                           config.excitation)
    summary: dict = {**(extra or {}), "config": asdict(config), "compensator": controller.name,
                     "dtype": controller.dtype.name, "planned_cycles": config.n_cycles,
                     "warmup_s": time.perf_counter() - tic,
                     "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                     "stop_reason": None, "fault": None, "servos": None}
    record = _Record()
    stats_at_start = bus.stats.as_dict()
    pending: BaseException | None = None
    csv_file = None
    try:
        try:
            csv_file = open(out / CSV_NAME, "w", newline="")
        except OSError as exc:
            raise LoopFault("log_failure", f"cannot open {out / CSV_NAME}: "
                                           f"{exc.strerror or exc}") from exc
        writer = csv.writer(csv_file)
        _append(writer, csv_file, csv_columns(config.read_load), "the header")
        if not stop.is_set():
            setup = prepare_servos(bus, config)
            summary["servos"] = asdict(setup)
            record.loop_stats_start = bus.stats.as_dict()
            _Cycles(bus, config, controller, refs, setup, writer, csv_file, record, stop).run(
                clock, sleep)
        summary["stop_reason"] = "interrupted" if stop.is_set() else "completed"
    except LoopFault as exc:
        summary["stop_reason"], summary["fault"] = exc.kind, str(exc)
    except ServoError as exc:
        summary["stop_reason"], summary["fault"] = "servo_error", str(exc)
        summary["fault_flags"] = list(exc.names)
    except (ServoTimeoutError, ProtocolError) as exc:  # at start-up (the loop holds samples)
        summary["stop_reason"], summary["fault"] = "communication", str(exc)
    except PortError as exc:
        summary["stop_reason"], summary["fault"] = "port_failure", str(exc)
    except KeyboardInterrupt:
        summary["stop_reason"] = "interrupted"
    except BaseException as exc:  # noqa: BLE001 -- shut down first, re-raise below
        summary["stop_reason"], summary["fault"] = "exception", f"{type(exc).__name__}: {exc}"
        pending = exc
    finally:
        loop_stats = (None if record.loop_stats_start is None
                      else _stats_since(bus, record.loop_stats_start))
        checks, summary["torque_off_error"] = _torque_off(bus, config.servo_ids)
        summary["torque_off"] = {str(i): check.confirmed for i, check in checks.items()}
        summary["torque_off_detail"] = {str(i): str(check) for i, check in checks.items()}
        log_error = _close_log(csv_file, out / CSV_NAME, summary["stop_reason"] == "log_failure")
        summary.update(_results(config, record, bus, stats_at_start, loop_stats))
        summary_error = _write_summary(out, summary)
        summary.update(log_error=log_error, summary_error=summary_error)
    if pending is not None:
        raise pending
    return summary


def _stats_since(bus: ServoBus, before: dict[str, int]) -> dict[str, int]:
    return {name: value - before[name] for name, value in bus.stats.as_dict().items()}


def _torque_off(bus: ServoBus, servo_ids) -> tuple[dict[int, TorqueOff], str | None]:
    """Torque off on every servo, checked per servo; never raises (a second Ctrl-C while it
    runs, or any other exception, is reported instead, so the log and summary are still
    written)."""
    try:
        return bus.torque_off_checked(servo_ids), None
    except (Exception, KeyboardInterrupt) as exc:  # noqa: BLE001 -- report, then go on
        log.error("torque off failed: %r", exc)
        why = f"the shutdown was cut short: {type(exc).__name__}: {exc}"
        return {i: TorqueOff(False, why) for i in servo_ids}, f"{type(exc).__name__}: {exc}"


def _percentiles(values: Sequence[float]) -> dict[str, float] | None:
    if not values:
        return None
    array = np.asarray(values)
    return {"median": float(np.median(array)), "p99": float(np.percentile(array, 99)),
            "max": float(array.max())}


def _results(config: LoopConfig, record: _Record, bus: ServoBus, stats_at_start: dict,
             loop_stats: dict | None) -> dict:
    cycles = record.cycles
    return {
        "cycles": cycles,
        "ise": [s / config.rate_hz for s in record.square_error_sum],
        "ise_definition": "sum over logged cycles k of (p_d,k - p_k)^2 / rate, rad^2 s (5.21)",
        "overruns": record.overruns,
        "late_s": _percentiles(record.late),
        "cycle_s": _percentiles(record.cycle),
        "step_us": _percentiles(record.step_us),
        "clipped_writes": record.clipped,
        "stale_samples": record.stale,
        "packets_per_cycle": (loop_stats["packets_sent"] / cycles
                              if loop_stats is not None and cycles else None),
        "loop_bus_stats": loop_stats,
        "bus_stats": _stats_since(bus, stats_at_start),
    }


def load_samples(path: Path | str) -> dict[str, np.ndarray]:
    """Read a ``samples.csv`` back as float columns (for checks and plots)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    data = np.array(body, dtype=float).reshape(len(body), len(header))
    return {name: data[:, i] for i, name in enumerate(header)}
