"""Gradient-based gain tuning through the differentiable closed loop, with a CMA-ES baseline.

One job per module: ``space`` (the gain boxes and the z <-> gains map), ``config``
(``TuneConfig``, its ranges and memory check), ``objective`` (the loss), ``accounting``
(cost in rollout equivalents), ``state`` (the resumable state files), ``optimizers`` (Adam,
L-BFGS, the polish, CMA-ES), ``lbfgs`` (the L-BFGS step), ``evaluation`` (the ensembles and
held-out metrics) and ``study`` (``tune_controller`` and ``run_tune``, the stages in order).
The files of a run are written by ``jaxuvms.reports.tune.write_tune_run``; the command is
``jaxuvms.cli.tune``.

The gains of one controller are tuned on its task (``TASK_OF``, ``jaxuvms.scenarios``): NN
(Sec. 3.2) and DL (Sec. 3.3) on the joint task (Sec. 3.4.2), TS (Sec. 4.2, adopted mapping) on
the end-effector triangle (Sec. 4.2.4), FC (Sec. 4.3) on the force task (Sec. 4.3.3), against
an ensemble of sampled plants (``jaxuvms.uncertainty``) whose members start at the task's
``initial_zeta`` plus the spec's offsets. The controller keeps its fixed nominal model
(``nominal_model(scenario_plant("default"))``), it never sees the sampled truth.

Any model (``--model``, ``TuneConfig.model`` / ``model_sha256``): NN and DL on the model's joint
task (``hold_and_sway``), ensembles of ``default_model_spec(model)`` as ``sweep --model`` draws
them, defaults and boxes around ``params_for(model)``, DL's ``mu`` capped over the horizon
(``space``); the gains file records the model, and a file or resume of another model is
refused naming it.

Parameterisation (``GainSpace``). Every tuned gain ``g`` is positive and bounded through a
log-sigmoid map of an unconstrained ``z``::

    g = exp(log lo + (log hi - log lo) * sigmoid(z))

so Adam's steps are relative changes, and no iterate (of Adam or of CMA-ES) can leave the box.
The boxes (``gain_bounds``) are what the closed loop bears at dt = 1 ms:

- NN (3.33): with the model exact, the error obeys ``e''' + K_D e'' + K_P e' + K_I e = 0`` per
  coordinate, Hurwitz iff ``K_D K_P > K_I``. Each of k_p, k_d, k_i, gamma lives in
  [default/4, default*4]; per coordinate the smallest ``K_D K_P`` of the box exceeds its largest
  ``K_I``: (12.5)(25) = 312 > 200 (roll, pitch, yaw), (12.5)(62.5) = 781 > 200 (x, y, z, q1),
  (25)(62.5) = 1562 > 400 (q2, q3); so every point of the box is Hurwitz, and the real parts of
  the poles (they sum to -K_D) stay above -400 1/s, 0.4 per 1 ms step.
- DL (3.61)-(3.66): the inner loop gives ``s_n`` the pole ``mu / lambda(M)``; an explicit
  1 ms step (tau held over the step) is stable for ``dt mu / lambda_min(M) < 2`` and monotone
  for ``< 1``. lambda_min of the nominal M along the joint task is 0.085 kg m^2
  (``lambda_min_along_joint_task``), so ``mu <= lambda_min / dt`` (85; the printed 150 sits at
  1.76, which is why it limit-cycles, SPEC section 5) and ``mu >= 50/4``. The outer loop's gain
  inside the saturation layer is ``rho_w / c_w`` (3.81)-(3.82): ``rho_w <= c_w / dt`` (3.0)
  keeps it <= 1 rad per step. k_n, k_w, rho_n, gamma: [default/4, default*4].
- TS (4.15)-(4.18): with the model exact, each task-space axis obeys
  ``e''' + K_v e'' + K_p e' + K_i e = 0`` (4.18), Hurwitz iff ``K_v K_p > K_i``; the defaults
  (4.35) are K_p = 10, K_v = 5, K_i = 5. A factor 4 would break it ((1.25)(2.5) = 3.1 < 20), so
  k_p, k_v, k_i live in [default/2, default*2]: (2.5)(5) = 12.5 > 10, every point Hurwitz, and
  the real parts of the poles stay above -K_v >= -10 1/s (0.01 per 1 ms step). k_xi (null-space
  damping (4.12), 20 1/s) and gamma ((4.27), 20): [default/4, default*4]; the largest k_xi,
  80 1/s, is dt k_xi = 0.08 per 1 ms step, well inside explicit stability (< 2) and monotone
  (< 1) damping.
- FC (4.38)-(4.39) read as in SPEC section 5 (``control.force``): while touching, the normal
  force error obeys ``f''' + k K_fv f'' + k K_fp f' + k K_fi f = 0`` (k = 1e4 N/m, the plane's
  stiffness), Hurwitz iff ``k K_fv K_fp > K_fi``. k_fp, k_fv, k_fi (0.01, 0.005, 0.005) live in
  [default/4, default*4]: (k K_fv)_min (k K_fp)_min = (12.5)(25) = 312 > (k K_fi)_max = 200.
  The fast pole at the box's stiff corner (k K_fv = 200 1/s) is near -200 1/s, 0.2 per 1 ms
  step, below 0.3/dt. The motion gains ``motion.k_p``, ``motion.k_v``, ``motion.k_i`` (the TS
  law along the approach and on the tangent plane) take TS's factor 2 for the same reason;
  the rest of the motion loop (k_xi, gamma, q, RBF) stays at its defaults.

Loss (``objective``): per member the task's weighted total ISE (``Task.total_ise``, SPEC
section 8) over the horizon: the plain sum over the nine coordinates of (3.85) for the joint
task, over the end-effector's x, y, z for the triangle, and for the force task x, y, z of the
approach plus the normal force error weighted by 1/k^2 (a force error counted as the depth
error that produces it). The ensemble loss is its mean (or CVaR at level
``cvar``: mean of the worst ``1 - cvar`` fraction), divided by the same loss of the
dissertation's gains on the training ensemble (so the defaults score 1). A member that diverges
is frozen by ``closed_loop``; its ISE is extrapolated to the horizon and charged a penalty of
``DIVERGED_PENALTY`` default losses. Effort constraint (``effort_penalty``, an exact penalty
rounded at its corner): with ``r_c`` the ensemble-mean RMS effort of coordinate c divided by
that of the default gains and ``x_c = max(0, r_c - (1 - effort_margin))``,
``effort_weight * sum_c huber(x_c)`` is added (c: the nine joint-space inputs tau, on every
task), ``huber(x) = x^2 / (2 delta)`` below ``delta = effort_smoothing`` and ``x - delta / 2``
above, so tuned gains do not buy their ISE with torque. The rounding matters because the
defaults sit on all nine constraint boundaries: with the plain ``max(0, .)`` the ratios'
last digits (rounding puts some a hair above 1) decided the start's gradient, which was the
penalty's slope (DL: norm 57 with it, 0.78 with the rounded corner) and threw
Adam's first steps away from the ISE descent; crossing a boundary later kicked the gradient
by the full slope again. DL is tuned with
``DL_SMOOTH`` (``tanh(s / eps)``) and evaluated with ``sign`` restored; TS and FC are trained
and evaluated as themselves. Rollouts are ``task.run`` (the plane's parameters built once and
passed in, so they are arguments of the compiled loss) with ``checkpoint=True``
(``closed_loop``'s two-level checkpointing).

Default horizons (``CONTROLLER_DEFAULTS``): NN and DL 1 s of the joint task; TS 5 s of the
triangle (half of its first side); FC 15 s of the force task, so that the approach (10 s;
contact near 9.3 s) is followed by about 5 s of pressing. TS's and FC's default iteration
counts (16, 4) are sized from the measured cost of one forward and one gradient evaluation on
8 members (TS: 4.4 s and 20.7 s, compiles 94 s and 240 s; FC: 5.4 s and 49 s, compiles 19 s
and 193 s; 2 shared cores at load 2-5) so that a default run of either takes about 15 minutes
on an idle 2-core machine (``DEFAULT_RUN_TIMES``).

Optimisers, all on the same loss, ensemble and ``z`` (``methods`` picks the gradient ones):

- ``run_adam``: optax Adam after global-norm clipping, inside ``optax.apply_if_finite`` (a
  non-finite gradient skips the update). Every iteration logs the loss and the gradient norm and
  saves the full state (z, optimiser state, history) to NPZ, so ``resume`` continues
  identically.
- ``run_lbfgs``: L-BFGS (``jaxuvms.lbfgs``): one gradient per iteration, the step length from
  an Armijo line search that spends forward evaluations only (1 equivalent each, against 7-14
  for a gradient). Adam's step is fixed in z units whatever the curvature; at the defaults
  every effort constraint is active, so along the ISE descent the penalty's curvature
  (``effort_weight / effort_smoothing``) limits the useful step, and L-BFGS learns that
  curvature from its pairs. State and history saved every iteration, like Adam's.
- ``run_cmaes``: CMA-ES (``cma``), starting at the defaults' z with step ``sigma0``; its state
  (pickled, inside the NPZ) is saved every generation too. Its budget defaults to the largest
  a gradient method spent.

The tuned gains written out are the best iterate (training loss) of the gradient method with
the lowest training loss; every method's best is evaluated on the held-out ensemble. The
rounded corner lets a penalised optimum sit a little above the effort constraint (by about
lambda delta / effort_weight, lambda the constraint's multiplier), so if that iterate uses more
effort than allowed on the training ensemble, ``polish`` continues from it with L-BFGS for
``polish_iterations`` on the same loss with margin ``effort_margin + effort_smoothing`` (the
corner wholly below the allowed effort; a penalty continuation), and the polished gains are
written out. The margin is an argument of the compiled loss, so this costs no compile.
Searching with that margin from the start does worse: at the defaults it sets the full slope
on all nine constraints (``benchmarks/README.md``, "L-BFGS beside Adam").

Checks before any work (``TuneConfig.validate``, ``jaxuvms.cli.tune.cmd_tune``): every number finite and inside
``FIELD_RANGES`` (the command line's options use the same ranges); sizes whose checkpointed
gradient or held-out trajectories would need more than ``argtypes.memory_limit`` (half the
machine's memory; ``memory_estimate``, ``check_fits_memory``) refused, naming the limit; ``--out`` proven writable; and on ``--resume``
every state file the run would read compared with the new configuration (``check_resume``:
each differing field named, saved value -> new value), before anything is sampled or compiled.

On a cluster (``run_tune(..., sharding=studies.cluster.member_sharding())``, ``jaxuvms tune``
with the cluster options of ``jaxuvms.cli.cluster``; ``docs/cluster.md``): the training
ensemble's ``plant`` and ``state0`` are global arrays whose member axis is sharded over a mesh
of every process's devices, each process drawing only its own rows
(``jax.make_array_from_process_local_data``; a member's draw depends only on its index, so the
rows are those of the one-process ensemble); the gains ``z`` enter the compiled loss and
gradient replicated, and the ensemble's mean (and CVaR's sort, the effort ratios) become
collectives that the partitioner inserts: no communication is written here. Inside the loss
the gains are copied to every member, the copies sharded as the members
(``objective._member_costs``), so that the gradient's sum over the members is one
all-reduce after the rollouts, not one per step of their reverse pass. The loss, aux
and gradient come back replicated, as arrays of each process, so Adam, L-BFGS, the polish and
CMA-ES run unchanged and identically on every process; only process 0 writes the state files
(``state.save_state``) and the run's files (``jaxuvms.cli.tune``), and ``--resume`` reads them
on every process (a shared ``--out``). The sum over members is reduced in another order than
on one process, so the loss and gradient agree with the one-process ones to rounding
(``tests/tune/test_tune_cluster.py``: 1e-12 relative), not bit for bit. Each program on the
sharded ensemble (the defaults' reference, the forward loss, the gradient) is a
``studies.cluster.Program``: compiled ahead once, checked to be the same program on every
process, then the processes meet at the coordination service's barrier (``--barrier-timeout``)
before its first and every later call, so no process enters a collective while another is
still compiling (Gloo's 30 s limit). The held-out evaluation is not sharded: every process
runs it whole, without collectives. ``members`` must be a multiple of the cluster's devices;
the memory check sizes a process's share of them.

Cost is counted in forward-rollout equivalents: one evaluation of the ensemble loss (all
members) is 1; one gradient evaluation is ``grad_cost_ratio`` = (time of value-and-gradient) /
(time of the forward loss), both measured on the compiled functions in the same run
(``measure_cost_ratio``).
"""
