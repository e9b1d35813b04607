"""Quaternion and rotation helpers. Quaternions are (w, x, y, z), body -> world (SPEC §2)."""

from __future__ import annotations

import jax.numpy as jnp


def quat_mul(a, b):
    """Hamilton product a ⊗ b of (..., 4) quaternions."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_to_rot(q):
    """(..., 4) unit quaternion -> (..., 3, 3) rotation matrix R (body -> world)."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    r = jnp.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(q.shape[:-1] + (3, 3))


def axis_angle_quat(axis, angle):
    """Quaternion of a rotation by ``angle`` about the unit ``axis`` (3,)."""
    half = 0.5 * jnp.asarray(angle)
    return jnp.concatenate([jnp.cos(half)[..., None], jnp.sin(half)[..., None] * jnp.asarray(axis)], axis=-1)


def euler_quat(roll, pitch, yaw):
    """q = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic z-y'-x'')."""
    qz = axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), yaw)
    qy = axis_angle_quat(jnp.array([0.0, 1.0, 0.0]), pitch)
    qx = axis_angle_quat(jnp.array([1.0, 0.0, 0.0]), roll)
    return quat_mul(quat_mul(qz, qy), qx)


def roll_pitch(q):
    """Roll and pitch of q for the z-y'-x'' convention of ``euler_quat``."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch


def yaw(q):
    """Yaw of q for the z-y'-x'' convention of ``euler_quat``."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def normalize(v, eps=1e-12):
    """v / |v| with a guarded norm (gradient-safe at zero)."""
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    return v * jnp.where(n2 > eps, 1.0 / jnp.sqrt(jnp.maximum(n2, eps)), 0.0)


def safe_norm(v, eps=1e-12):
    """|v| whose gradient is finite at zero."""
    n2 = jnp.sum(v * v, axis=-1)
    return jnp.where(n2 > eps, jnp.sqrt(jnp.maximum(n2, eps)), 0.0)
