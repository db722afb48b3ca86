"""Records the main job's joint-task ISE (``tests/data/joint_task_ise.json``): two periods of
(3.85) at 1 kHz, RK4, float64, each of BS, NN and DL on its defaults, matched and with SPEC
section 7's mismatch and current, on the seed's ``UVMSParams``.

The file in the repository was written at commit 0dcce62, the last with the seed's own scalar
fast path (``dynamics.recursive``, ``dynamics.nominal``), which the generic dynamics
(``dynamics.chain``) then replaced; ``tests/control/test_any_model.py`` holds today's code to
it at 1e-10 relative (issue 15: the seed model reproduces the earlier numbers).

    git worktree add /tmp/old 0dcce62
    PYTHONPATH=/tmp/old python tests/data/record_joint_task_ise.py tests/data/joint_task_ise.json
"""

import json
import subprocess
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxuvms  # noqa: E402
from jaxuvms.control import BS, DL, NN  # noqa: E402
from jaxuvms.control.mismatch import nominal_model, with_plant_current  # noqa: E402
from jaxuvms.dynamics import State, seed_uvms  # noqa: E402
from jaxuvms.studies.joint_task import JointTaskConfig  # noqa: E402
from jaxuvms.studies.scenarios import TASKS  # noqa: E402


def main(out):
    config, task = JointTaskConfig(), TASKS["joint"]
    state0 = State(task.initial_zeta(jnp.float64), jnp.zeros(9))
    ise = {}
    for controller in (BS, NN, DL):
        for mismatch in ("matched", "default"):
            true = seed_uvms()
            res = task.run(controller, controller.default_params(),
                           nominal_model(true, mismatch), with_plant_current(true, mismatch),
                           state0, config.n_steps, config.dt, decimation=config.decimation)
            assert not bool(res.diverged)
            ise[f"{controller.name}/{mismatch}"] = np.asarray(res.metrics.ise).tolist()
            print(controller.name, mismatch, ise[f"{controller.name}/{mismatch}"], flush=True)
    here = jaxuvms.__file__.rsplit("/jaxuvms/", 1)[0]
    commit = subprocess.run(["git", "-C", here, "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    with open(out, "w") as f:
        json.dump({"commit": commit, "n_steps": config.n_steps, "dt": config.dt,
                   "ise": ise}, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main(sys.argv[1])
