"""The run configuration (``QPGConfig``): environment, networks, QPG's optimisation and the run's bookkeeping.

Every route's run directory describes its policy by one of these (config.json): the networks' sizes and the
environment they were trained on. QPG's trainer (``mjx_gap.algos.qpg``) reads all of it; the other routes set the
fields that describe their policy."""

from __future__ import annotations

import dataclasses

from mjx_gap import groups
from mjx_gap.env import EnvConfig
from mjx_gap.groups import replace


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """The networks: sizes and kinds of the actor and the critic (SPEC §10)."""

    log_std_init: float = -3.5
    """Initial log σ of the exploration noise (SPEC §6: −1 drifts a hovering drone out of tolerance; −2
    still made QPG unable to learn hover on CPU, −3.5 learnt it: docs/DEVIATIONS.md)."""
    hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer sizes of the privileged actor and of the critic."""
    layer_norm: bool = True
    """LayerNorm after each hidden layer of the privileged actor and the critic."""
    actor: str = "mlp"
    """"mlp": privileged expert (stage 1); "visual": CNN+GRU on masks + low-dim values (stage 2; needs
    env.visual=True). The critic always sees the privileged observation (asymmetric in stage 2)."""
    visual_features: int = 32
    """Visual actor: the flattened CNN output is projected to this many features before the GRU (0: fed directly,
    as SPEC §10 states: 12 M parameters, most of them the GRU's input weights)."""
    visual_moments: bool = False
    """Visual actor: also feed the GRU the mask's fixed image moments (``render.mask_moments``: per camera view
    the outline's pixel fraction, centroid, second moments, bounding box and border contacts)."""
    visual_encoder_grad: str = "scan"
    """Visual actor: how the CNN encoder's gradient is taken. "scan": through the rollout's scan, one convolution's
    backward pass a step; "batched": the rollout computes the features with the encoder's parameters stopped, takes
    the gradient with respect to them (∂L/∂f_t, through zero offsets), and one batched vector-Jacobian product of the
    encoder over the horizon's masks gives the encoder's gradient. The same gradient (the masks are constants);
    on the CPU "batched" is about four times faster, and it holds the first-layer
    activations of all h × E masks at once (about 12 GB at 1,024 × 64)."""


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """The optimisers of the actor and the critic (Adam with a global-norm clip)."""

    actor_lr: float = 5e-4
    """Actor learning rate (Adam, decaying linearly to 0 over ``iterations``)."""
    critic_lr: float = 2e-3
    """Critic learning rate (Adam, decaying linearly to 0 over ``iterations``)."""
    betas: tuple[float, float] = (0.7, 0.95)
    """Adam betas (SHAC's reference)."""
    grad_clip: float = 1.0
    """Global-norm clip of the actor's and the critic's gradients."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """The run's bookkeeping: seed, periodic evaluation, checkpoints, logging, time limit."""

    seed: int = 0
    """Seed of the networks' initialisation, the resets and the exploration noise."""
    eval_every: int = 50
    """Evaluate every K iterations (0: never during training)."""
    eval_envs: int = 256
    """Episodes per evaluation during training."""
    eval_full: bool = True
    """Evaluate on SPEC §5's full reset distribution (False: on the training distribution, for diagnosis)."""
    checkpoint_every: int = 50
    """Write the resumable checkpoint every K iterations."""
    tensorboard: bool = True
    """Also write the per-iteration and evaluation metrics as TensorBoard events under <out>/tb (tensorboardX; skipped
    with a note where it is not installed). The CSVs are always written."""
    max_minutes: float = 0.0
    """Stop (and checkpoint) after this many minutes of this run (0: no limit)."""


@dataclasses.dataclass(frozen=True)
class QPGConfig:
    """Stage-1 training configuration. Defaults are SPEC §10's values or recorded deviations."""

    env: EnvConfig = EnvConfig()
    """Task configuration (physics backend, reward, reset distribution)."""
    net: NetworkConfig = NetworkConfig()
    """The networks."""
    optim: OptimConfig = OptimConfig()
    """The optimisers."""
    run: RunConfig = RunConfig()
    """Seed, evaluation, checkpoints, logging and time limit."""
    num_envs: int = 1024
    """Parallel environments."""
    horizon: int = 64
    """Short horizon h (500 with critic=False is full-episode BPTT)."""
    iterations: int = 25000
    """Maximum iterations (the learning rates decay linearly to 0 over them)."""
    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """TD-λ λ."""
    critic: bool = True
    """Use a critic (False: no bootstrap, pure BPTT over the horizon)."""
    value_grad: bool = True
    """Back-propagate through the terminal value (False: the QPG-without-value-gradient baseline)."""
    value_grad_warmup: int = 100
    """Iterations before the terminal value's gradient is used (the critic learns first; its values are
    bootstrapped from the start). Early critics fitted to a few iterations of data have slopes the actor
    exploits: the drone flies off along them and the critic follows (docs/DEVIATIONS.md)."""
    value_grad_ramp: int = 100
    """Iterations over which the value gradient's weight then rises linearly from 0 to 1."""
    critic_epochs: int = 8
    """Critic passes over each iteration's rollout."""
    critic_minibatches: int = 4
    """Minibatches per critic pass."""
    target_alpha: float = 0.2
    """Soft target update: target <- α target + (1 - α) critic."""
    reward_scale: float = 0.1
    """Rewards are multiplied by this in the losses (value normalisation; see docs/DEVIATIONS.md)."""
    critic_from: str = ""
    """Warm start: copy critic, target critic and normaliser from this stage-1 run directory."""
    init_from: str = ""
    """Fine-tune: start actor, critic, target critic and normaliser from this run directory (same layer sizes);
    optimisers and learning-rate schedules start afresh."""
    init_critic: bool = True
    """With ``init_from``: False copies the actor alone; the critic, target critic and normaliser are then fresh,
    or warm-started from ``critic_from`` (a fitted visual actor fine-tuned with a cold-start critic)."""
    roll_curriculum: bool = False
    """Automatic gate-roll curriculum: train on ±roll_start_deg, widen by roll_step_deg (up to env.gate_roll_max)
    whenever a periodic evaluation on SPEC's start distribution restricted to the current roll range reaches
    roll_threshold success. The range is part of the checkpoint (resume continues it)."""
    roll_start_deg: float = 0.0
    """Roll curriculum: the initial training roll range ±[deg]."""
    roll_step_deg: float = 10.0
    """Roll curriculum: the widening step [deg]."""
    roll_threshold: float = 0.6
    """Roll curriculum: the success on the current range at which it widens."""
    past_gate_on_clean: float = 0.0
    """Training curriculum: 0 (off), or the fraction of episodes that start past the gate (``env.start_past_gate``'s
    starts) from the first periodic evaluation of the training range (the roll curriculum's, else the full
    distribution) in which at least half of the episodes pass the opening cleanly, for the rest of the run. From
    iteration 0 such starts let seeds learn to hover where they start; from a policy that already passes, they show
    the critic the hover at the goal that it has not found (docs/results/stage1/revised/floor)."""
    absorbing_termination: bool = False
    """True: a termination (floor, out of bounds, non-finite) bootstraps with r_T / (1 - gamma), the value of staying
    in the final state for ever at its reward, instead of SPEC's 0 (its gradient weighted like the critic's). A fall
    then costs what it leads to, where 0 is a value cliff above a critic's negative values after the pass
    (docs/results/stage1/revised/floor)."""
    train_critic: bool = True
    """False freezes the critic (the frozen-critic ablation)."""
    obs_gradient: bool = False
    """True lets the actor's observations carry gradient (back-propagation through the closed loop, as in SHAC);
    False is QPG's stop-gradient on every observation (the paper). An ablation."""
    desync: bool = True
    """Start the worlds at random points of their first episode (step counter uniform in [0, 500)), so that
    every batch mixes all phases of an episode (docs/DEVIATIONS.md)."""

    def __post_init__(self):
        if self.horizon < 1 or self.num_envs < 1 or self.iterations < 1:
            raise ValueError("horizon, num_envs and iterations must be positive")
        if not (0.0 < self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError(f"gamma must lie in (0, 1] and lam in [0, 1], got gamma={self.gamma}, lam={self.lam}")
        if not (self.optim.actor_lr > 0 and self.optim.critic_lr > 0 and self.optim.grad_clip > 0):
            raise ValueError(
                f"actor_lr, critic_lr and grad_clip must be positive, got {self.optim.actor_lr}, "
                f"{self.optim.critic_lr}, {self.optim.grad_clip} (train_critic=False freezes the critic)"
            )
        if not (0.0 <= self.target_alpha <= 1.0 and self.reward_scale > 0):
            raise ValueError(
                f"target_alpha must lie in [0, 1] and reward_scale be positive, got {self.target_alpha}, "
                f"{self.reward_scale}"
            )
        if not 0.0 <= self.past_gate_on_clean < 1.0:
            raise ValueError(f"past_gate_on_clean must lie in [0, 1), got {self.past_gate_on_clean}")
        if self.past_gate_on_clean > 0 and self.env.start_past_gate > 0:
            raise ValueError(
                "past_gate_on_clean and env.start_past_gate both set past-gate starts: set one of them "
                f"(got {self.past_gate_on_clean} and {self.env.start_past_gate})"
            )
        if self.absorbing_termination and self.gamma >= 1.0:
            raise ValueError(f"absorbing_termination needs gamma < 1 (r_T / (1 - gamma)), got gamma={self.gamma}")
        if self.net.actor not in ("mlp", "visual"):
            raise ValueError(f"actor must be 'mlp' or 'visual', got {self.net.actor!r}")
        if self.net.actor == "visual" and not self.env.visual:
            raise ValueError("actor='visual' needs EnvConfig(visual=True)")
        if (self.horizon * self.num_envs) % self.critic_minibatches:
            raise ValueError("horizon * num_envs must divide into critic_minibatches")
        if not self.init_critic and self.net.actor == "mlp":
            raise ValueError(
                "init_critic=False is for the visual actor: the privileged actor reads the normaliser, "
                "which belongs to it"
            )
        if self.net.visual_encoder_grad not in ("scan", "batched"):
            raise ValueError(f"visual_encoder_grad must be 'scan' or 'batched', got {self.net.visual_encoder_grad!r}")


QPGConfig.GROUPS = {"net": NetworkConfig, "optim": OptimConfig, "run": RunConfig}
GROUPS = QPGConfig.GROUPS


def group_of(name: str) -> str | None:
    """The sub-config of QPGConfig holding the field ``name`` ("net", "optim" or "run"), or None."""
    return groups.group_of(QPGConfig, name)


def make_config(**fields) -> QPGConfig:
    """A QPGConfig from SPEC's defaults with ``fields`` changed, sub-configs' fields by their own names."""
    return replace(QPGConfig(), **fields)
