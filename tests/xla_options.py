"""XLA options for the tests' long-running programs.

The suite compiles with XLA's backend unoptimised (conftest.py): most of its programs run a few steps and
compile far more than they run. A task's batch of episodes that runs hundreds of control steps is the other
kind: there XLA's optimised backend (its default level) costs more compile and saves more run time. Measured
per task batch on the 2-core CPU with each batch a vmap of its episodes' scans (the batches are one scan of
the vmapped step, envs.base.scan_rows, which traces and compiles in less), a fresh process each, unoptimised /
optimised seconds for the whole batch: box 30.6 / 21.8, cube 29.1 / 24.7, LRot 41.7 / 30.7, friction_finger
25.1 / 21.6, while the insertion tasks' 50-step batches and the goal tasks' are faster unoptimised (peg 19.1 /
21.1, the arm's peg 39.2 / 46.3, bring_near_orient 22.4 / 30.2). With another batch compiling beside it, as
the suite's two workers run, LRot's batch took 53.5 / 39.2 s and 51.7 / 38.7 s in two rounds. Optimised code
is not bitwise the same for every row of a vmapped batch (vector lanes against the remainder): cube's repeated
episode then differs from its original by 5e-8, and tests/test_envs.py checks that a key gives bitwise the
same episode anywhere in the batch, so cube's batch stays unoptimised.

XLA CPU's older emitters (the suite's XLA_FLAGS, conftest.py) compile the batches faster: the whole batch with
/ without them, the two side by side in fresh processes with empty caches, s: peg 11.3 / 14.7, gear 14.8 /
18.5, RJ-45 15.5 / 19.7, cube 17.6 / 28.9, LRot 35.9 / 37.7, friction_finger 24.3 / 32.6, bring_near 17.5 /
20.0, bring_near_orient 20.4 / 24.1, reach_waypoints 13.1 / 15.6, bimanual 18.2 / 24.8; placing 24.1 / 24.2.
Box (18.5 / 21.9) optimised with them repeats an episode only to 4e-8, so box and placing compile with the
fusion emitters.
"""

import functools

import jax

from rlfd.agents.off_policy import OffPolicy

# Per program (Lowered.compile's options override XLA_FLAGS for that program only).
OPTIMISED = {"xla_backend_optimization_level": 2, "xla_llvm_disable_expensive_passes": False}
# The task batches compiled with OPTIMISED: each measured faster, its repeated episode still bitwise equal.
OPTIMISED_BATCHES = ("box_insertion_2d", "lrot", "friction_finger")
# The batches compiled with the fusion emitters; the others with the older ones. No batch is an off-policy
# learner's update, the program the older emitters miscompile (docs/performance.md §3.6).
FUSION_EMITTER_BATCHES = ("box_insertion_2d", "placing")


def batch_options(name: str) -> dict:
    """The extra XLA options task `name`'s batch compiles with (compile_cache.jit_for's `options`)."""
    options = {**(OPTIMISED if name in OPTIMISED_BATCHES else {})}
    options["xla_cpu_use_fusion_emitters"] = name in FUSION_EMITTER_BATCHES  # whatever XLA_FLAGS say
    return options


# The off-policy learners' programs, jitted by a test, compile as train.py compiles them on a CPU: with the
# fusion emitters that the suite's XLA_FLAGS turn off elsewhere (conftest.py).
jit_off_policy = functools.partial(jax.jit, compiler_options=OffPolicy.cpu_compiler_options)
