"""Rollout videos: a policy's inference episode rendered by MuJoCo, the tank level beside it.

Frames come from MuJoCo's own renderer (``mujoco.Renderer``) on the episode's states,
copied from MJX to MuJoCo C one step at a time; the task's markers (the reacher's target)
are added to the scene as decoration-only spheres, so the model is not changed. Each frame
gets a side panel with the tank level as a bar (against ``Emax``, or the episode's highest
level when ``Emax`` is infinite) and its value. MP4 (H.264) through imageio's ffmpeg.

The OpenGL backend is ``MUJOCO_GL``, read when MuJoCo is first imported: ``egl`` (GPU
machines, and Mesa's software EGL on a CPU machine) or ``osmesa``. The command lines set it
(:func:`nebjax.entry.prepare_process`) to ``egl`` unless it is already set, or to ``disable``
where libEGL is missing (``egl`` would make importing MuJoCo fail); a script of your own calls
``prepare_process()`` before it imports MuJoCo, or sets ``MUJOCO_GL``.
:func:`check_rendering` says why rendering cannot work here, or returns None.
"""

from __future__ import annotations

import numpy as np

PANEL = 90  # pixels of the tank panel


def check_rendering() -> str | None:
    """None if MuJoCo can render and MP4s can be written here; else the reason why not."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return "imageio-ffmpeg is not installed (it is in requirements.lock)"
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        renderer = mujoco.Renderer(model, 8, 8)
        renderer.close()
    except Exception as e:  # the GL platform's own error, whatever it is
        gl = _gl() or "unset; set it (egl, osmesa) before MuJoCo's first import"
        return f"MuJoCo cannot render here (MUJOCO_GL={gl}): {type(e).__name__}: {e}"
    return None


def _gl() -> str:
    import os

    return os.environ.get("MUJOCO_GL", "")


def rollout(trainer, actor_params, seed: int = 0, length: int | None = None, sweep=None):
    """One inference episode (:func:`train.episode.inference_episode`, one jitted program):
    per step the MJX state's positions, the task's markers and the tank level. Returns
    ``(frames, env)``, a frame a dict of the step's records."""
    from train.episode import inference_episode

    records, env = inference_episode(trainer, actor_params, seed, length, sweep)
    steps = len(records["energy"])
    return [{k: _at(v, t) for k, v in records.items()} for t in range(steps)], env


def _at(value, t: int):
    """Step ``t`` of a record; the markers stay a list of ``(pos, radius, rgba)``."""
    if isinstance(value, list | tuple):
        return [tuple(np.asarray(x)[t] for x in marker) for marker in value]
    return value[t]


def _camera(model):
    import mujoco

    if any(model.camera(i).name == "track" for i in range(model.ncam)):
        return "track"
    cam = mujoco.MjvCamera()  # planar tasks: from above, centred on the base
    cam.lookat[:] = (0.0, 0.0, model.stat.center[2])
    cam.distance = 3.0 * model.stat.extent
    cam.elevation, cam.azimuth = -90.0, 90.0
    return cam


def _add_marker(scene, pos, radius, rgba):
    import mujoco

    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(
        scene.geoms[scene.ngeom],
        mujoco.mjtGeom.mjGEOM_SPHERE,
        np.array([radius, 0, 0], np.float64),
        np.asarray(pos, np.float64),
        np.eye(3).flatten(),
        np.asarray(rgba, np.float32),
    )
    scene.ngeom += 1


def _panel(height: int, energy: float, top: float, decoupled: bool) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (PANEL, height), (30, 30, 30))
    draw = ImageDraw.Draw(img)
    x0, x1, y0, y1 = 30, 60, 30, height - 30
    draw.rectangle([x0, y0, x1, y1], outline=(200, 200, 200))
    frac = float(np.clip(energy / top, 0.0, 1.0)) if top > 0 else 0.0
    colour = (int(255 * (1 - frac)), int(200 * frac), 60)
    draw.rectangle([x0 + 1, y1 - int(frac * (y1 - y0)), x1 - 1, y1 - 1], fill=colour)
    draw.text((8, 8), "tank", fill=(230, 230, 230))
    draw.text((8, height - 24), f"{energy:.2f} J", fill=(230, 230, 230))
    if decoupled:
        draw.text((4, height // 2), "decoupled", fill=(255, 80, 80))
    return np.asarray(img)


def render_frames(env, frames, width: int = 480, height: int = 360) -> list[np.ndarray]:
    """RGB frames ``(height, width + PANEL, 3)``: the scene and the tank panel."""
    import mujoco

    task = env.unwrapped
    model = task.mj_model
    data = mujoco.MjData(model)
    camera = _camera(model)
    e_max = float(np.asarray(env.tank.e_max))
    top = e_max if np.isfinite(e_max) else max(float(f["energy"]) for f in frames) or 1.0
    out = []
    renderer = mujoco.Renderer(model, height, width)
    try:
        for f in frames:
            data.qpos[:] = f["qpos"]
            data.qvel[:] = f["qvel"]
            if model.nmocap:
                data.mocap_pos[:] = f["mocap_pos"]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera)
            for pos, radius, rgba in f["markers"]:
                _add_marker(renderer.scene, pos, radius, rgba)
            scene = renderer.render()
            panel = _panel(height, float(f["energy"]), top, bool(f["decoupled"]))
            out.append(np.concatenate([scene, panel], axis=1))
    finally:
        renderer.close()
    return out


def write_mp4(path: str, frames: list[np.ndarray], fps: float) -> None:
    """Frames to an H.264 MP4 (written to ``path + ".tmp.mp4"``, then renamed)."""
    import os

    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    tmp = path + ".tmp.mp4"
    writer = imageio_ffmpeg.write_frames(
        tmp, (w, h), fps=fps, codec="libx264", pix_fmt_out="yuv420p", macro_block_size=2
    )
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame))
    writer.close()
    os.replace(tmp, path)


def rollout_video(
    trainer, actor_params, path: str, seed: int = 0, length=None, sweep=None, width=480, height=360
) -> dict:
    """Render one inference episode to ``path`` (MP4); returns a summary of the episode."""
    reason = check_rendering()
    if reason:
        raise RuntimeError(f"cannot write {path}: {reason}")
    frames, env = rollout(trainer, actor_params, seed, length, sweep)
    images = render_frames(env, frames, width, height)
    dt = float(env.unwrapped.dt)
    write_mp4(path, images, fps=1.0 / dt)
    levels = [float(f["energy"]) for f in frames]
    return {
        "path": path,
        "frames": len(images),
        "fps": 1.0 / dt,
        "min_energy": min(levels),
        "max_energy": max(levels),
        "decoupled_steps": int(sum(bool(f["decoupled"]) for f in frames)),
    }
