"""XLA:CPU compiling each rollout's ``while`` loop as one kernel: the commands' default
(``jaxuvms --loops one-kernel``); ``--loops xla-default`` or
``JAXUVMS_XLA_LOOPS=xla-default`` leaves XLA's own setting. The library itself does not change
XLA's settings: from Python, call :func:`enable` before JAX computes anything.

Since JAX 0.4.32 XLA:CPU executes a program as a sequence of "thunks", one per fused kernel,
called one after another by a runtime; a closed-loop step of this package is more than a
thousand small kernels (the scalar CRBA and RNEA of every RK4 stage, the controller, the
bookkeeping), so for small batches the runtime's per-kernel overhead, not arithmetic, sets
the time. XLA has a pass for this (``SmallWhileLoopHoistingPass``): a ``while`` loop whose
cost analysis accesses fewer bytes than ``xla_cpu_small_while_loop_byte_threshold`` (default
1024) is compiled as one function, the whole loop in one kernel. ``one-kernel`` raises the
threshold to ``THRESHOLD``, so every rollout of this package runs that way, whatever its batch.

What it changes (``python benchmarks/xla_loops.py``; benchmarks/README.md, "One kernel per
loop"): the same numbers, one trajectory 12-16x faster (the closed loops ~10 us per 1 ms step
instead of 100-160), 64 members 2-4x, 1024 members 1.4x, the checkpointed gradient at one
member 34-40x, but its XLA compile 1.1-1.8x longer (two runs on one machine). A loop is then
one kernel on one thread: a single call no longer spreads its batch over XLA's thread pool, so
use several calls at once for several cores, as ``jaxuvms sweep --workers auto`` does (one
chunk thread per core).

With the loop one kernel, the loop body is one LLVM function with basic blocks of tens of
thousands of instructions, and LLVM's machine scheduler (``MachineScheduler``, after
instruction selection) builds a dependence graph over each block. For BS's closed loop vmapped
over four gain sets with the models as arguments (the program of
``tests/control/test_closed_loop.py::test_unstable_gain_flags_its_member_and_leaves_the_others_unchanged``)
that graph grew past 22 GB: a stack taken during the compile was in
``ScheduleDAGMILive::schedule`` / ``SUnit::ComputeDepth``, after LLVM's IR optimisation had
finished. ``one-kernel`` therefore also sets LLVM's ``-enable-misched=false``
(``SCHEDULER``), and ``tests/test_xla_cpu.py`` compiles that program under an 8 GiB
address-space limit. An out-of-order x86 core reorders instructions itself; what the
scheduler's absence costs at run time is measured in ``benchmarks/xla_loops.py``.

The option is read when JAX starts its CPU backend, i.e. at the first computation, so
:func:`enable` must run before anything is computed (``main`` calls it before the command). An
explicit ``xla_cpu_small_while_loop_byte_threshold`` or ``-enable-misched`` in ``XLA_FLAGS``
is kept.

Both are XLA backend options: XLA reads a key that starts with ``xla_`` itself and hands the
others to LLVM's option parser (so ``-enable-misched`` keeps its dash). A jaxlib without the
pass ignores the threshold (jaxlib 0.4.32-0.6 had ``--xla_cpu_use_thunk_runtime=false``
instead, a flag that stops a jaxlib which lacks it).
"""

from __future__ import annotations

import os
import re

OPTION = "xla_cpu_small_while_loop_byte_threshold"
THRESHOLD = 1_000_000_000  # bytes: larger than any rollout of this package accesses
SCHEDULER = "-enable-misched"  # LLVM's machine scheduler (llvm/lib/CodeGen/MachineScheduler)
ONE_KERNEL = {OPTION: str(THRESHOLD), SCHEDULER: "false"}
_FLAG = "--xla_backend_extra_options="
_EXTRA = re.compile(re.escape(_FLAG) + r"(\S*)")
ENV = "JAXUVMS_XLA_LOOPS"
MODES = ("one-kernel", "xla-default")  # the first is the commands' default


def resolve(option: str | None) -> str:
    """The mode the option (else ``JAXUVMS_XLA_LOOPS``, else ``"one-kernel"``) names; a
    value not in ``MODES`` is refused with a ``ValueError`` naming the variable and the
    choices."""
    if option is not None:
        return option
    value = os.environ.get(ENV, MODES[0]).strip().lower()
    if value not in MODES:
        raise ValueError(f"{ENV} must be one of {', '.join(MODES)}; got {value!r}")
    return value


def with_small_loops(xla_flags: str) -> str:
    """``xla_flags`` (the value of ``XLA_FLAGS``) with every ``ONE_KERNEL`` entry among
    XLA's backend options, merged into the last ``--xla_backend_extra_options`` given (XLA
    reads only the last one); an entry whose key that one already sets is left as given."""
    given = list(_EXTRA.finditer(xla_flags))
    entries = [e for e in given[-1].group(1).split(",") if e] if given else []
    keys = {e.partition("=")[0] for e in entries}
    added = [f"{k}={v}" for k, v in ONE_KERNEL.items() if k not in keys]
    if not added:
        return xla_flags
    merged = _FLAG + ",".join(entries + added)
    if not given:
        return f"{xla_flags} {merged}".strip()
    last = given[-1]
    return xla_flags[:last.start()] + merged + xla_flags[last.end():]


def enable(environ=os.environ) -> str:
    """Set ``XLA_FLAGS`` in ``environ`` to :func:`with_small_loops` of its value; returns it.

    Takes effect if it runs before JAX's CPU backend starts (the first computation), in this
    process and in every process it starts."""
    environ["XLA_FLAGS"] = with_small_loops(environ.get("XLA_FLAGS", ""))
    return environ["XLA_FLAGS"]
