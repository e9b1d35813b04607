"""Plant parameters and the exact zero-order-hold inner loop (SPEC §4.1, §4.2 step 1).

The inner loop is linear, so its exact discretisation over one physics interval is a matrix
exponential. It is computed once per (parameters, dt) on the host in float64 with SciPy and cached;
the jitted step only applies the resulting 2x2 matrix and scalar decay.
"""

from __future__ import annotations

import dataclasses
import functools

import jax.numpy as jnp
import numpy as np
import scipy.linalg

GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class PlantParams:
    """Quadrotor plant (SPEC §4.1). Frozen and hashable: safe as a static jit argument."""

    mass: float = 1.279
    """Mass m [kg]."""
    omega_n: float = 100.0
    """Body-rate natural frequency ω_n [rad/s]."""
    zeta: float = 1.0
    """Body-rate damping ratio ζ."""
    k_rate: float = 0.58
    """Body-rate DC gain K."""
    tau_thrust: float = 0.0125
    """Thrust time constant τ [s]."""
    thrust_max: float = 50.0
    """Maximum collective thrust T_max [N]."""
    rate_max: float = 10.0
    """Maximum commanded body rate ω_max [rad/s], each axis."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"PlantParams.{f.name} must be a finite positive number, got {v!r}")

    @classmethod
    def nominal(cls) -> PlantParams:
        return cls()

    @classmethod
    def revised(cls) -> PlantParams:
        return cls(mass=1.407, omega_n=70.0, zeta=0.8, k_rate=0.75, tau_thrust=0.025)

    @property
    def hover_thrust(self) -> float:
        return self.mass * GRAVITY

    @property
    def hover_action(self) -> np.ndarray:
        """(4,) action that commands hover: u0 = 2 m g / T_max - 1, zero rates."""
        return np.array([2.0 * self.hover_thrust / self.thrust_max - 1.0, 0.0, 0.0, 0.0], np.float32)


def rate_filter_matrices(params: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A, B) of one body-rate axis, state (ω̇, ω), input ω_ref."""
    wn, z, k = params.omega_n, params.zeta, params.k_rate
    a = np.array([[-2.0 * z * wn, -(wn**2)], [1.0, 0.0]])
    b = np.array([[wn**2 * k], [0.0]])
    return a, b


@dataclasses.dataclass(frozen=True)
class InnerLoop:
    """Exact ZOH discretisation of the inner loop over dt (SPEC §4.2 step 1).

    rate: (ω̇, ω)_{i+1} = Ad (ω̇, ω)_i + Bd ω_ref, per axis;  thrust: T_{i+1} = a T_i + (1 - a) T_ref.
    """

    ad: np.ndarray  # (2, 2)
    bd: np.ndarray  # (2,)
    thrust_decay: float

    def step(self, rate_dot, rate, thrust, rate_ref, thrust_ref):
        """rate_dot, rate, rate_ref: (3,); thrust, thrust_ref: (). Returns the updated triple."""
        ad = jnp.asarray(self.ad, jnp.float32)
        bd = jnp.asarray(self.bd, jnp.float32)
        new_rate_dot = ad[0, 0] * rate_dot + ad[0, 1] * rate + bd[0] * rate_ref
        new_rate = ad[1, 0] * rate_dot + ad[1, 1] * rate + bd[1] * rate_ref
        a = self.thrust_decay
        new_thrust = a * thrust + (1.0 - a) * thrust_ref
        return new_rate_dot, new_rate, new_thrust


@functools.lru_cache(maxsize=64)
def inner_loop(params: PlantParams, dt: float) -> InnerLoop:
    """The discretised inner loop for (params, dt), computed once and cached."""
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    a, b = rate_filter_matrices(params)
    # Augmented-matrix trick: expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]].
    aug = np.zeros((3, 3))
    aug[:2, :2] = a
    aug[:2, 2:] = b
    e = scipy.linalg.expm(aug * dt)
    return InnerLoop(ad=e[:2, :2].copy(), bd=e[:2, 2].copy(), thrust_decay=float(np.exp(-dt / params.tau_thrust)))


def action_to_refs(params: PlantParams, action):
    """(4,) action in [-1, 1] -> (T_ref (), ω_ref (3,)) per SPEC §4.1."""
    thrust_ref = 0.5 * params.thrust_max * (action[..., 0] + 1.0)
    rate_ref = params.rate_max * action[..., 1:4]
    return thrust_ref, rate_ref
