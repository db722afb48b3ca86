"""Compensators of the AX-12A bench (Sec. 5.4), one pure jitted step per law.

Every law is ``step(params, state, measurement, reference) -> (state, command)`` and runs once
per sample (16 Hz in the dissertation), unchanged in the simulated bench (``jaxuvms.bench_sim``)
and in the hardware loop. Angles are joint angles with 0 rad at 512 counts; the goal is clipped
to the servo range (0..1023 counts) by whoever writes it, not here.

* ``open``:   ``p_in = p_d`` with full torque (the uncompensated servo).
* ``pid``:    ``p_in = p_d + K_p e + K_i sum(e) T + K_d (e_k - e_{k-1}) / T`` (Sec. 5.5.4),
  ``T`` the sample period in seconds (textbook form, default) or ``T = 1`` (per-sample form);
  SPEC section 7 explains why the choice decides the result.
* ``nn``:     ``p_in = p_d + W_k^T h(e_k)``, ``W_{k+1} = W_k + gamma h(e_k) e_k^T`` (5.8)-(5.15).
* ``torque``: computed torque + PID + RBF (5.4)-(5.7) on the nominal arm model, written through
  the direction trick of Sec. 5.5.3: goal 0 counts with torque limit ``|tau|`` for a negative
  torque, goal 1023 counts with ``|tau|`` for a positive one.

The error is ``e = p_d - p`` (5.8) on the measured (quantised) position.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp

from jaxuvms.control.rbf import rbf_features, rbf_output
from jaxuvms.control.references import quintic_segments
from jaxuvms.dynamics import bench_arm
from jaxuvms.dynamics.bench_arm import BenchMeasurement, BenchParams

MODES = ("open", "pid", "nn", "torque")
N_JOINTS = bench_arm.N_JOINTS
RATE_HZ = 16.0  # Sec. 5.5.1
TRAJECTORY_START_DEG = (40.0, 10.0, -40.0, 0.0)  # q_s, Sec. 5.5.1
TRAJECTORY_END_DEG = (90.0, -60.0, 10.0, -50.0)  # q_e, Sec. 5.5.1
SEGMENT_DURATION = 10.0  # s, out in 10 s and back in 10 s
GOAL_MIN_RAD = bench_arm.counts_to_rad(0.0)  # direction trick: goal 0 counts
GOAL_MAX_RAD = bench_arm.counts_to_rad(float(bench_arm.POSITION_MAX_COUNTS))  # 1023 counts

__all__ = [
    "MODES", "BenchMeasurement", "BenchReference", "BenchCommand", "Compensator", "compensator",
    "bench_reference", "PIDParams", "NeuralParams", "TorqueParams", "pid_params",
    "torque_params", "open_loop_step", "pid_step", "neural_position_step", "torque_mode_step",
    "torque_to_command", "pid_lyapunov_closed_form",
]


class BenchReference(NamedTuple):
    """Desired joint angles ``position`` (4,) rad and rates ``velocity`` (4,) rad/s."""

    position: jax.Array
    velocity: jax.Array


class BenchCommand(NamedTuple):
    """Goal position ``goal`` (4,) rad and ``torque_limit`` (4,) fraction 0..1 of max torque."""

    goal: jax.Array
    torque_limit: jax.Array


class Compensator(NamedTuple):
    """A law's name, ``default_params(dtype)``, ``init(params)`` and jitted ``step``."""

    name: str
    default_params: Callable[[Any], Any]
    init: Callable[[Any], Any]
    step: Callable[..., tuple[Any, BenchCommand]]


def bench_reference(k, rate_hz=RATE_HZ) -> BenchReference:
    """The Chapter 5 trajectory at integer sample ``k`` (t = k / rate_hz), Sec. 5.5.1.

    Quintic rest-to-rest from q_s = [40, 10, -40, 0] deg to q_e = [90, -60, 10, -50] deg in
    10 s and back in 10 s, held at q_s afterwards.
    """
    start = [math.radians(a) for a in TRAJECTORY_START_DEG]
    end = [math.radians(a) for a in TRAJECTORY_END_DEG]
    ref = quintic_segments(k, 1.0 / rate_hz, [start, end, start], SEGMENT_DURATION)
    return BenchReference(ref.pos, ref.vel)


def _full_torque(reference: BenchReference):
    return jnp.ones_like(reference.position)


# --- open loop -------------------------------------------------------------------------------

class OpenLoopParams(NamedTuple):
    """The open loop has no parameters."""


def _open_default(dtype=None) -> OpenLoopParams:
    del dtype
    return OpenLoopParams()


def _open_init(params: OpenLoopParams):
    del params
    return ()


@jax.jit
def open_loop_step(params, state, measurement: BenchMeasurement, reference: BenchReference):
    """``p_in = p_d`` at full torque (the servo's own controller alone, Fig. 5.8)."""
    del params, measurement
    return state, BenchCommand(reference.position, _full_torque(reference))


# --- PID on the input ------------------------------------------------------------------------

@chex.dataclass(frozen=True, mappable_dataclass=False)
class PIDParams:
    """PID on the input position (Sec. 5.5.4): K_p = K_i = 0.1, K_d = 0.05.

    ``time_unit`` s is the T of ``K_i sum(e) T + K_d delta(e) / T``: the sample period 1/16 s
    (textbook form, K_i in 1/s and K_d in s) or 1.0 (per-sample form, gains per sample).
    """

    k_p: jax.Array  # (4,)
    k_i: jax.Array  # (4,)
    k_d: jax.Array  # (4,)
    time_unit: jax.Array  # ()


class PIDState(NamedTuple):
    integral: jax.Array  # (4,) sum of e_k T
    previous_error: jax.Array  # (4,)
    started: jax.Array  # () 0 before the first sample (no derivative kick)


def pid_params(per_sample: bool = False, rate_hz: float = RATE_HZ, dtype=None) -> PIDParams:
    """Sec. 5.5.4's gains in the textbook form (default) or the per-sample form."""
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return PIDParams(k_p=f([0.1] * N_JOINTS), k_i=f([0.1] * N_JOINTS),
                     k_d=f([0.05] * N_JOINTS),
                     time_unit=f(1.0 if per_sample else 1.0 / rate_hz))


def _pid_default(dtype=None) -> PIDParams:
    return pid_params(dtype=dtype)


def _pid_init(params: PIDParams) -> PIDState:
    z = jnp.zeros_like(params.k_p)
    return PIDState(z, z, jnp.zeros((), z.dtype))


@jax.jit
def pid_step(params: PIDParams, state: PIDState, measurement: BenchMeasurement,
             reference: BenchReference):
    """``p_in = p_d + K_p e_k + K_i sum_{j<=k} e_j T + K_d (e_k - e_{k-1}) / T``."""
    e = reference.position - measurement.position  # (5.8)
    integral = state.integral + e * params.time_unit
    derivative = state.started * (e - state.previous_error) / params.time_unit
    correction = params.k_p * e + params.k_i * integral + params.k_d * derivative
    new_state = PIDState(integral, e, jnp.ones_like(state.started))
    return new_state, BenchCommand(reference.position + correction, _full_torque(reference))


# --- neural position compensator (5.8)-(5.15) ------------------------------------------------

@chex.dataclass(frozen=True, mappable_dataclass=False)
class NeuralParams:
    """RBF position compensator, Sec. 5.5.4: centres -2..2, widths 1 (5.19), W0 = 1e-4 (5.20),
    gamma = 0.03."""

    rbf_centres: jax.Array  # (5,) c_j = level_j * 1_4
    rbf_widths: jax.Array  # (5,) b_j
    gamma: jax.Array  # ()
    w0: jax.Array  # () initial value of every weight


class NeuralState(NamedTuple):
    weights: jax.Array  # (5, 4) W_k


def _neural_default(dtype=None) -> NeuralParams:
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return NeuralParams(rbf_centres=f([-2.0, -1.0, 0.0, 1.0, 2.0]), rbf_widths=f([1.0] * 5),
                        gamma=f(0.03), w0=f(1e-4))


def _neural_init(params: NeuralParams) -> NeuralState:
    return NeuralState(jnp.full((params.rbf_centres.shape[0], N_JOINTS), params.w0))


@jax.jit
def neural_position_step(params: NeuralParams, state: NeuralState,
                         measurement: BenchMeasurement, reference: BenchReference):
    """``p_IN,k = p_d,k + W_k^T h(e_k)`` (5.10)-(5.11); ``W_{k+1} = W_k + gamma h e_k^T``
    (5.14)-(5.15), the steepest descent of ``Err = e^T e / 2`` (5.12)-(5.13) with the servo's
    input-output slope taken as positive."""
    e = reference.position - measurement.position  # (5.8)
    h = rbf_features(e, params.rbf_centres, params.rbf_widths)
    p_neural = rbf_output(state.weights, h)  # (5.11)
    weights = state.weights + params.gamma * jnp.outer(h, e)  # (5.14)-(5.15)
    command = BenchCommand(reference.position + p_neural, _full_torque(reference))
    return NeuralState(weights), command


# --- torque mode (5.4)-(5.7) -----------------------------------------------------------------

@chex.dataclass(frozen=True, mappable_dataclass=False)
class TorqueParams:
    """Torque-mode law, Sec. 5.5.3, on the controller's nominal arm ``nominal``.

    ``friction`` N m is f_fric-hat = 80, 80, 100, 100 counts; gains K_p, K_d, K_i as printed.
    The text gives no gamma, P or Q for (5.6); Chapter 3's Q = 200 I and gamma = 50 (3.54)
    are taken. ``period`` s is the sample period for the integral, the adaptive law and the
    finite-difference reference acceleration.
    """

    nominal: BenchParams
    friction: jax.Array  # (4,) N m, static friction level of f_fric-hat
    k_p: jax.Array  # (4,) 1/s^2
    k_d: jax.Array  # (4,) 1/s
    k_i: jax.Array  # (4,) 1/s^3
    q: jax.Array  # () Q = q I_12
    gamma: jax.Array  # ()
    w0: jax.Array  # () initial weight, W^T = 1_{4x5} (5.18)
    rbf_centres: jax.Array  # (5,) c_j = level_j * 1_12 (5.16)
    rbf_widths: jax.Array  # (5,) b (5.17)
    period: jax.Array  # () s


class TorqueState(NamedTuple):
    integral: jax.Array  # (4,) int e
    weights: jax.Array  # (5, 4) W
    previous_velocity: jax.Array  # (4,) reference velocity at the previous sample
    started: jax.Array  # () 0 before the first sample


def torque_params(rate_hz: float = RATE_HZ, dtype=None) -> TorqueParams:
    """Sec. 5.5.3's values at ``rate_hz``, nominal model = the seed bench."""
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    counts = 1.5 / bench_arm.MAGNITUDE_MAX  # N m per torque count
    return TorqueParams(
        nominal=bench_arm.seed_bench(dtype),
        friction=f([80 * counts, 80 * counts, 100 * counts, 100 * counts]),
        k_p=f([480.0, 540.0, 2010.0, 2340.0]), k_d=f([20.0, 20.0, 30.0, 30.0]),
        k_i=f([40.0, 40.0, 60.0, 60.0]), q=f(200.0), gamma=f(50.0), w0=f(1.0),
        rbf_centres=f([-2.0, -1.0, 0.0, 1.0, 2.0]), rbf_widths=f([1.0] * 5),
        period=f(1.0 / rate_hz),
    )


def _torque_default(dtype=None) -> TorqueParams:
    return torque_params(dtype=dtype)


def _torque_init(params: TorqueParams) -> TorqueState:
    z = jnp.zeros_like(params.k_p)
    return TorqueState(z, jnp.full((params.rbf_centres.shape[0], N_JOINTS), params.w0), z,
                       jnp.zeros((), z.dtype))


def pid_lyapunov_closed_form(k_i, k_p, k_d, q):
    """``pid_lyapunov_blocks`` (``jaxuvms.control.lyapunov``, the reference) written out: P of
    ``P E + E^T P = -q I`` for each joint's ``E = [[0, 1, 0], [0, 0, 1], [-k_i, -k_p, -k_d]]``,
    (n, 3, 3), element-wise (no linear solve, so no LAPACK call in the per-sample step).

    With ``a, b, c = k_i, k_p, k_d`` (Hurwitz: ``a, c > 0``, ``b c > a``) the six equations
    give ``p13 = q / (2 a)``, ``p33 = q (a b + a + c) / (2 a (b c - a))``,
    ``p23 = c p33 - q / 2``, ``p12 = c p13 + a p33``, ``p11 = b p13 + a p23`` and
    ``p22 = c p23 + b p33 - p13``.
    """
    a, b, c = k_i, k_p, k_d
    p13 = q / (2.0 * a)
    p33 = q * (a * b + a + c) / (2.0 * a * (b * c - a))
    p23 = c * p33 - 0.5 * q
    p12 = c * p13 + a * p33
    p11 = b * p13 + a * p23
    p22 = c * p23 + b * p33 - p13
    return jnp.stack([jnp.stack([p11, p12, p13], -1), jnp.stack([p12, p22, p23], -1),
                      jnp.stack([p13, p23, p33], -1)], -2)


def torque_to_command(tau, stall_torque) -> BenchCommand:
    """Direction trick (Sec. 5.5.3): ``tau < 0`` -> (0 counts, |tau|), else (1023, |tau|).

    The torque limit is ``|tau| / stall_torque`` clipped to 0..1.
    """
    goal = jnp.where(tau < 0.0, GOAL_MIN_RAD, GOAL_MAX_RAD).astype(tau.dtype)
    return BenchCommand(goal, jnp.clip(jnp.abs(tau) / stall_torque, 0.0, 1.0))


@jax.jit
def torque_mode_step(params: TorqueParams, state: TorqueState,
                     measurement: BenchMeasurement, reference: BenchReference):
    """``tau = M(ddq_d + K_d de + K_p e + K_i int e) + C dq + G + f_fric + M W^T h(s)``,
    (5.4)-(5.5), ``W_dot = gamma h s^T P F`` (5.6), ``s = [int e; e; de]``, F = [0 0 I]^T.

    All model terms are the nominal ones at the measured state, in one call of
    ``bench_arm.inverse_dynamics``, i.e. ``dynamics.chain``'s RNEA on ``bench_arm.arm_model``;
    P is ``pid_lyapunov_closed_form`` of the gains (no linear solve in the compiled step).
    ``f_fric`` is the static friction estimate in the direction of the desired motion,
    ``f tanh(dq_d / v_s)``: at the
    measured speed it would vanish whenever a joint sticks, so breakaway would never be
    compensated (the servo reports 0 below 0.0116 rad/s). The reference acceleration is the
    backward difference of the reference velocity (the interface carries position and
    velocity only).
    F of (5.7) is printed as a 12-vector; read as ``[0_{4x8} I_4]^T`` like (3.54).
    """
    nominal, dt = params.nominal, params.period
    q, dq = measurement.position, measurement.velocity
    e = reference.position - q
    e_dot = reference.velocity - dq
    integral = state.integral + e * dt
    acc_ref = state.started * (reference.velocity - state.previous_velocity) / dt
    s = jnp.concatenate([integral, e, e_dot])
    h = rbf_features(s, params.rbf_centres, params.rbf_widths)
    f_hat = rbf_output(state.weights, h)
    friction = params.friction * jnp.tanh(reference.velocity / nominal.friction_velocity)
    tau = bench_arm.inverse_dynamics(
        nominal, q, dq,
        acc_ref + params.k_d * e_dot + params.k_p * e + params.k_i * integral + f_hat,
    ) + friction  # (5.4)-(5.5)
    p = pid_lyapunov_closed_form(params.k_i, params.k_p, params.k_d, params.q)  # (4, 3, 3)
    x = jnp.stack([integral, e, e_dot], axis=-1)  # (4, 3)
    ptf_s = jnp.einsum("ij,ij->i", p[:, 2, :], x)  # (s^T P F)_i
    weights = state.weights + dt * params.gamma * jnp.outer(h, ptf_s)  # (5.6)
    new_state = TorqueState(integral, weights, reference.velocity,
                            jnp.ones_like(state.started))
    return new_state, torque_to_command(tau, nominal.stall_torque)


_COMPENSATORS = {
    "open": Compensator("open", _open_default, _open_init, open_loop_step),
    "pid": Compensator("pid", _pid_default, _pid_init, pid_step),
    "nn": Compensator("nn", _neural_default, _neural_init, neural_position_step),
    "torque": Compensator("torque", _torque_default, _torque_init, torque_mode_step),
}


def compensator(mode: str) -> Compensator:
    """The compensator for ``mode``, one of ``MODES``."""
    if mode not in _COMPENSATORS:
        raise ValueError(f"mode: must be one of {MODES}, got {mode!r}")
    return _COMPENSATORS[mode]


# The bench's compensator variants (simulated bench, hardware loop): name -> (law, parameter
# constructor (rate_hz, dtype)); "pid_per_sample" is the PID with per-sample gains (Sec. 5.5.1).
VARIANTS = {
    "open": ("open", lambda rate, dtype: compensator("open").default_params(dtype)),
    "pid": ("pid", lambda rate, dtype: pid_params(False, rate, dtype)),
    "pid_per_sample": ("pid", lambda rate, dtype: pid_params(True, rate, dtype)),
    "nn": ("nn", lambda rate, dtype: compensator("nn").default_params(dtype)),
    "torque": ("torque", lambda rate, dtype: torque_params(rate, dtype)),
}
