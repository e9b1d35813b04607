"""mjx_gap: agile quadrotor gap traversal with differentiable simulation on MuJoCo MJX.

Modules (data flows one way: plant -> physics -> env -> algos -> train):
  plant     PlantParams and the exact inner-loop discretisation      (SPEC §4.1)
  geometry  Gate pytree, OBB corners, separating-axis collision test  (SPEC §3, §9)
  physics   QuadState, full_step (mjx | jax), surrogate_step, align   (SPEC §4)
  render    analytic two-camera binary gate masks                     (SPEC §8)
  env       single-world reset/step, rewards, observations            (SPEC §5-§7)
"""

__version__ = "0.1.0"
