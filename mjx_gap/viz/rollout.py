"""Offscreen rollout video: chase camera, the two analytic mask views the policy sees, and an overlay.

    python -m viz.rollout --checkpoint DIR --out FILE.mp4 [--suite train|real|shapes] [--seed S]
    python -m viz.rollout --out hover.mp4            # no checkpoint: a hover policy

The episode is rolled out jitted (poses, masks and flags only); frames are rendered on the host with
mujoco.Renderer (MUJOCO_GL=egl, falling back to osmesa) and written with imageio/ffmpeg. Renders are for
viewing only and never feed a policy.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

import numpy as np


def _ensure_gl():
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl"


def rollout(env_cfg, policy, key, steps=None):
    """Jitted single episode. Returns a dict of host arrays: pos (T,3), quat (T,4), mask (T,84,W) uint8,
    speed, traversed, collided, success (T,), gate center/quat, goal, T = steps until done (inclusive)."""
    import jax
    import jax.numpy as jnp

    from mjx_gap.env import GapEnv
    from mjx_gap.policy import as_policy
    from mjx_gap.render import render_masks

    env = GapEnv(env_cfg)
    pol = as_policy(policy)
    steps = steps or env_cfg.episode_steps

    @jax.jit
    def run(key):
        s0 = env.reset(key)

        def body(c, _):
            s, hc = c
            a, hc = pol.step(s.obs, hc)
            nxt = env.step(s, a)
            mask = render_masks(nxt.quad.pos, nxt.quad.quat, nxt.gate, env_cfg.rig).astype(jnp.uint8)
            out = dict(
                pos=nxt.quad.pos,
                quat=nxt.quad.quat,
                vel=nxt.quad.vel,
                mask=mask,
                speed=nxt.metrics["speed"],
                traversed=nxt.metrics["traversed"],
                collided=nxt.metrics["collision"],
                success=nxt.metrics["success"],
                done=nxt.done,
            )
            return (nxt, hc), out

        _, traj = jax.lax.scan(body, (s0, jnp.zeros(pol.carry_dim)), None, length=steps)
        first = dict(
            pos=s0.quad.pos,
            quat=s0.quad.quat,
            mask=render_masks(s0.quad.pos, s0.quad.quat, s0.gate, env_cfg.rig).astype(jnp.uint8),
        )
        return traj, first, s0.gate.center, s0.gate.quat, s0.goal

    traj, first, gc, gq, goal = jax.device_get(run(key))
    done = np.asarray(traj["done"])
    n = int(np.argmax(done)) + 1 if done.any() else steps
    out = {k: np.asarray(v[:n]) for k, v in traj.items()}
    for k in ("pos", "quat", "mask"):
        out[k] = np.concatenate([np.asarray(first[k])[None], out[k]])
    for k in ("speed", "traversed", "collided", "success"):
        out[k] = np.concatenate([[0 if k != "speed" else 0.0], out[k]])
    out.update(gate_center=np.asarray(gc), gate_quat=np.asarray(gq), goal=np.asarray(goal))
    return out


def with_contact_response(traj, shape="rectangle", seconds=1.0, dt=0.01, substeps=10):
    """For viewing only: if the episode ended in a collision, continue it for ``seconds`` in MuJoCo on the host
    with the constraint solver on (the drone, motors cut at impact, hits the frame and falls to the floor), so a
    crash looks like one. Training and evaluation never use this. Returns a new trajectory dict."""
    import mujoco

    from mjx_gap.physics import build_model

    hit = np.flatnonzero(np.asarray(traj["collided"]))
    if hit.size == 0:
        return traj
    k = int(hit[0])
    m = build_model(shape=shape, dt=dt / substeps, contact_response=True)
    d = mujoco.MjData(m)
    d.qpos[:3], d.qpos[3:7] = traj["pos"][k], traj["quat"][k]
    d.qvel[:3] = traj["vel"][k - 1] if k > 0 else 0.0
    d.mocap_pos[0], d.mocap_quat[0] = traj["gate_center"], traj["gate_quat"]
    d.mocap_pos[1] = traj["goal"]
    pos, quat, speed = [], [], []
    for _ in range(int(round(seconds / dt))):
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        pos.append(d.qpos[:3].copy())
        quat.append(d.qpos[3:7].copy())
        speed.append(float(np.linalg.norm(d.qvel[:3])))
    n = len(pos)
    out = dict(traj)
    out["pos"] = np.concatenate([traj["pos"][: k + 1], np.array(pos)])
    out["quat"] = np.concatenate([traj["quat"][: k + 1], np.array(quat)])
    out["speed"] = np.concatenate([traj["speed"][: k + 1], np.array(speed)])
    out["mask"] = np.concatenate([traj["mask"][: k + 1], np.repeat(traj["mask"][k : k + 1], n, axis=0)])
    for key in ("traversed", "collided", "success"):
        out[key] = np.concatenate([traj[key][: k + 1], np.repeat(traj[key][k : k + 1], n)])
    return out


def render_frames(traj, shape="rectangle", width=640, height=360, every=2, dt=0.01):
    """Host rendering: a chase camera above the mask strip, with a text overlay. Returns a list of frames."""
    _ensure_gl()
    import mujoco
    from PIL import Image, ImageDraw

    from mjx_gap.physics import build_model

    m = build_model(shape=shape)
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    d = mujoco.MjData(m)
    renderer = mujoco.Renderer(m, height, width)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    gq = traj["gate_quat"]
    gate_yaw = math.degrees(math.atan2(2 * (gq[0] * gq[3] + gq[1] * gq[2]), 1 - 2 * (gq[2] ** 2 + gq[3] ** 2)))
    frames = []
    try:
        for k in range(0, len(traj["pos"]), every):
            d.qpos[:3], d.qpos[3:7] = traj["pos"][k], traj["quat"][k]
            d.mocap_pos[0], d.mocap_quat[0] = traj["gate_center"], gq
            d.mocap_pos[1] = traj["goal"]
            mujoco.mj_forward(m, d)
            cam.lookat[:] = 0.5 * (traj["pos"][k] + traj["gate_center"])
            cam.distance = 2.2 + 0.5 * float(np.linalg.norm(traj["pos"][k] - traj["gate_center"]))
            cam.azimuth = gate_yaw - 150.0
            cam.elevation = -18.0
            renderer.update_scene(d, camera=cam)
            rgb = renderer.render()
            mask = traj["mask"][k] * 255
            mask_img = Image.fromarray(mask.astype(np.uint8)).resize(
                (width, int(width * mask.shape[0] / mask.shape[1])), Image.NEAREST
            )
            # H.264 codes 16-pixel macroblocks: black strips right and below keep the frame as drawn, never resized
            canvas = Image.new("RGB", (-(-width // 16) * 16, -(-(height + mask_img.height) // 16) * 16))
            canvas.paste(Image.fromarray(rgb), (0, 0))
            canvas.paste(mask_img.convert("RGB"), (0, height))
            draw = ImageDraw.Draw(canvas)
            flags = []
            if traj["traversed"][k]:
                flags.append("traversed")
            if traj["collided"][k]:
                flags.append("COLLIDED")
            if traj["success"][k]:
                flags.append("SUCCESS")
            text = f"t={k * dt:4.2f}s  speed={traj['speed'][k]:4.2f} m/s  {' '.join(flags)}"
            draw.rectangle([0, 0, width, 18], fill=(0, 0, 0))
            draw.text((6, 3), text, fill=(255, 255, 255))
            draw.text((6, height + 3), "policy's view: left camera | right camera", fill=(255, 200, 0))
            frames.append(np.asarray(canvas))
    finally:
        renderer.close()
    return frames


def write_video(frames, path, fps=50):
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("no frames to write")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".part.mp4"
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=16, quality=7) as w:
        for f in frames:
            w.append_data(f)
    os.replace(tmp, path)


def hover_policy(params):
    import jax.numpy as jnp

    hover = jnp.asarray(params.hover_action)
    return lambda obs: hover


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="run directory (none: hover policy)")
    ap.add_argument("--out", required=True, help="output .mp4")
    ap.add_argument("--suite", default="train", choices=("train", "real", "shapes"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--physics", default="mjx", choices=("mjx", "jax"))
    ap.add_argument("--still", default=None, help="also save one frame (near the crossing) as PNG here")
    ap.add_argument("--gate-roll-max-deg", type=float, default=None, help="limit the gate roll to ±deg (not SPEC's)")
    ap.add_argument(
        "--contact-response",
        action="store_true",
        help="after a collision, continue 1 s in MuJoCo with contacts pushing (viewing only)",
    )
    ap.add_argument(
        "--roll-from-config",
        action="store_true",
        help="limit the gate roll to the range the checkpoint was trained on (for a roll-curriculum run: "
        "the widest range its curriculum evaluation passed)",
    )
    from mjx_gap.train.evaluate import add_readout_flying_args, readout_overrides

    add_readout_flying_args(ap)
    a = ap.parse_args(argv)
    if a.checkpoint and not os.path.exists(os.path.join(a.checkpoint, "config.json")):
        ap.error(f"--checkpoint {a.checkpoint}: no config.json there (not a run directory)")
    _ensure_gl()  # before mujoco is first imported
    over = readout_overrides(ap, a)
    import jax

    from mjx_gap.env import EnvConfig, limit_gate_roll
    from mjx_gap.evaluation import suite_configs

    if a.checkpoint:
        from mjx_gap.algos.qpg.train import mastered_roll
        from mjx_gap.algos.readout.train import is_readout_run, load_readout_policy
        from mjx_gap.policy import load_policy, make_policy

        if is_readout_run(a.checkpoint):
            try:
                cfg, policy = load_readout_policy(a.checkpoint, **over)
            except ValueError as e:
                ap.error(str(e))
            if over:
                print(f"note: the readout flown with {over} in place of its run's settings")
            env_cfg = cfg.env
        else:
            cfg, ap_, stats, _, _ = load_policy(a.checkpoint)
            env_cfg, policy = cfg.env, make_policy(cfg, ap_, stats)
        trained_roll = mastered_roll(a.checkpoint, cfg)
    else:
        env_cfg = EnvConfig()
        policy = hover_policy(env_cfg.params)
        trained_roll = env_cfg.gate_roll_max
    env_cfg = suite_configs(dataclasses.replace(env_cfg, physics=a.physics), a.suite)[0][1]
    roll = math.radians(a.gate_roll_max_deg) if a.gate_roll_max_deg is not None else None
    if a.roll_from_config and trained_roll < math.radians(90.0) - 1e-6:
        roll = trained_roll
    if roll is not None:
        env_cfg = limit_gate_roll(env_cfg, roll)
        print(f"note: gate roll limited to ±{math.degrees(roll):g}° (not SPEC's full range)")
    traj = rollout(env_cfg, policy, jax.random.PRNGKey(a.seed))
    if a.contact_response:
        traj = with_contact_response(traj, env_cfg.gate_shape)
    frames = render_frames(traj, env_cfg.gate_shape)
    write_video(frames, a.out)
    outcome = (
        "success"
        if traj["success"].any()
        else ("collision" if traj["collided"].any() else ("traversed" if traj["traversed"].any() else "no pass"))
    )
    print(f"wrote {a.out}: {len(frames)} frames, {len(traj['pos']) - 1} control steps, outcome: {outcome}")
    if a.still:
        from PIL import Image

        idx = int(np.argmax(traj["traversed"])) // 2 if traj["traversed"].any() else len(frames) // 2
        Image.fromarray(frames[min(idx, len(frames) - 1)]).save(a.still)
        print(f"wrote {a.still}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
