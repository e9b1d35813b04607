"""Short-horizon actor-critic on quasi-analytical policy gradients (QPG; SHAC's actor loss with
stop-gradiented observations). Baselines are options of the same trainer: full-episode BPTT
(``critic=False, horizon=500``) and QPG without the value gradient (``value_grad=False``)."""

from mjx_gap.algos.qpg.losses import actor_objective, td_lambda
from mjx_gap.algos.qpg.train import TrainState, make_trainer
from mjx_gap.config import QPGConfig

# The host loop is mjx_gap.algos.qpg.train.train (not re-exported, so the name `train` stays the module).
__all__ = ["QPGConfig", "TrainState", "actor_objective", "make_trainer", "td_lambda"]
