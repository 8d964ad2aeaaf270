"""Watch a policy: `python -m td3fg_jax.render run_dir=RUN out=episode.html` (or .gif, .mp4, .png).

A deterministic episode of a run's actor (or its frozen generator, `policy=generator`), or a
trajectory of a demo dataset (`demos=FILE episode=K`), drawn either as
- HTML: Brax's own viewer (`brax.io.html`), which needs no OpenGL (the page loads Brax's viewer
  script from its CDN when it is opened), or as
- frames from MuJoCo's renderer: `.gif`, `.mp4` (H.264 through imageio's ffmpeg: the `video` extra), or `.png`, a strip
  of `frames` frames across the episode. These need an OpenGL backend: MUJOCO_GL=egl on a GPU
  machine, or MUJOCO_GL=osmesa with `apt-get install libosmesa6` on a CPU (the command line's
  default when no display is set and OSMesa is installed).

Demo datasets keep observations, not simulator states. For the Brax locomotion envs, whose
observations are the joint positions without the root's horizontal position, followed by the
joint velocities, the state is rebuilt from each observation and the root's position
integrated from its velocity; other envs cannot render demos.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import os
import re
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from td3fg_jax import cli, config as C, parser
from td3fg_jax.core import envs
from td3fg_jax.data import demos as demo_io
from td3fg_jax.policy import POLICIES, PolicyError, policy_of_run, run_config
from td3fg_jax.storage import layout
from td3fg_jax.training import records

# root coordinates each env leaves out of its observation (Brax's exclude_current_positions)
EXCLUDED_ROOT = {"ant": 2, "halfcheetah": 1, "walker2d": 1, "hopper": 1, "humanoid": 2, "humanoidstandup": 2,
                 "swimmer": 2}


class RenderError(RuntimeError):
    """Something the user can fix: a missing OpenGL backend, a bad output name, an unrenderable source."""


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    run_dir: str = C.setting("", "the run whose policy to render", path=True)
    seed: int = C.setting(-1, "which seed of the run (-1 = its first)")
    policy: str = C.setting("actor", "actor (the latest checkpoint) or generator (the frozen BC policy)",
                            POLICIES)
    episodes: int = C.setting(1, "deterministic episodes, one after another")
    demos: str = C.setting("", "render a demo dataset's trajectory instead of a policy", path=True)
    env: str = C.setting("", "the env of demos= (default: the dataset's metadata)")
    episode: int = C.setting(0, "which trajectory of demos=")
    out: str = C.setting("", "output: .html (no OpenGL), .gif, .mp4 or .png (a strip of frames)", path=True)
    overwrite: bool = C.setting(False, "replace an existing file at out (otherwise refused before any rollout)")
    frames: int = C.setting(4, ".png: frames in the strip")
    max_steps: int = C.setting(0, "draw only the first this many steps (0 = all); long episodes leave the floor")
    width: int = C.setting(320, "frame width in pixels")
    height: int = C.setting(240, "frame height in pixels")
    stride: int = C.setting(0, ".gif/.mp4: keep every stride-th frame (0 = .gif at most 150 frames, about 1-3 MB at "
                               "320x240; .mp4 every frame)")


FIELDS = {f.name: f for f in dataclasses.fields(RenderConfig)}


def rollout(env, policy, key, episode_length: int, episodes: int):
    """Physics states of deterministic episodes, each cut at its termination."""
    def one_episode(key):
        physics, obs = env.reset(key)

        def step(carry, _):
            physics, obs, alive = carry
            physics, obs, _, terminated = env.step(physics, policy(obs))
            return (physics, obs, alive & (terminated == 0)), (physics, alive)

        _, (states, alive) = jax.lax.scan(step, (physics, obs, True), None, length=episode_length)
        return states, alive

    run = jax.jit(one_episode)
    frames = []
    for key in jax.random.split(key, episodes):
        states, alive = jax.device_get(run(key))
        count = int(np.sum(alive)) + 1 if not alive.all() else len(alive)  # the terminating step is shown
        frames += [jax.tree.map(lambda x: x[i], states) for i in range(min(count, len(alive)))]
    return frames


def states_from_demos(path: str, env_name: str, episode: int):
    """Brax pipeline states rebuilt from one demo trajectory's observations."""
    data = demo_io.load(path)
    env_name = env_name or data.metadata.get("env", "")
    if env_name not in EXCLUDED_ROOT:
        raise RenderError(f"rendering demos needs a Brax locomotion env ({', '.join(EXCLUDED_ROOT)}); got "
                          f"env={env_name or '(none in the metadata)'}: pass env=")
    if not 0 <= episode < len(data.episode_starts):
        raise RenderError(f"episode={episode}: the dataset has episodes 0..{len(data.episode_starts) - 1}")
    env = envs.make(env_name, data.metadata.get("backend", "mjx"))
    brax_env = env.physics_env if hasattr(env, "physics_env") else None
    sys_ = brax_env.sys
    nq, nv, skip = sys_.nq, sys_.nv, EXCLUDED_ROOT[env_name]
    start, length = int(data.episode_starts[episode]), int(data.episode_lengths[episode])
    obs = np.asarray(data.observations[start:start + length], np.float64)
    if obs.shape[1] < nq - skip + nv:
        raise RenderError(f"{path}: observations have {obs.shape[1]} dims, fewer than {env_name}'s positions and "
                          "velocities; they cannot be turned back into states")
    root = np.zeros(skip)
    init = jax.jit(lambda q, qd: brax_env.pipeline_init(q, qd))
    states = []
    for row in obs:
        qvel = row[nq - skip:nq - skip + nv]
        states.append(jax.device_get(init(jnp.asarray(np.concatenate([root, row[:nq - skip]]), jnp.float32),
                                          jnp.asarray(qvel, jnp.float32))))
        root = root + qvel[:skip] * brax_env.dt  # the root's horizontal position, integrated
    return env, states


def write_html(env, states, out: str) -> None:
    from brax.io import html

    brax_env = env.physics_env
    text = html.render(brax_env.sys.tree_replace({"opt.timestep": brax_env.dt}), [s.pipeline_state if hasattr(
        s, "pipeline_state") else s for s in states])
    tmp = f"{out}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, out)


def make_renderer(model, width: int, height: int):
    """MuJoCo's offscreen renderer, or one RenderError line naming the missing OpenGL backend."""
    import mujoco

    # GLFW (MuJoCo's default backend) warns once per failed call before MuJoCo raises; the reasons
    # go into the one error line instead of a stack of warnings above it
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            return mujoco.Renderer(model, height, width)
        except Exception as err:
            glfw_said = (re.sub(r"^\(\d+\) b?'(.*)'$", r"GLFW: \1", str(w.message)) for w in caught)
            said = "; ".join(dict.fromkeys(glfw_said))
            raise RenderError(f"MuJoCo's renderer found no OpenGL backend (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}: "
                              f"{type(err).__name__}: {err}{f'; before it: {said}' if said else ''}). Use MUJOCO_GL=egl "
                              "on a GPU machine, or MUJOCO_GL=osmesa after `apt-get install libosmesa6`; out=*.html "
                              "needs no OpenGL.") from None


def check_frames_backend() -> None:
    """Make (and close) a renderer of an empty scene, so that a missing backend is reported before
    any rollout."""
    import mujoco

    make_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()


def frames_of(env, states, width: int, height: int) -> list:
    import mujoco

    brax_env = env.physics_env
    model = copy.copy(brax_env.sys.mj_model)
    for geom in range(model.ngeom):  # finite floor planes drawn without end: a fast policy runs off Brax's floor
        if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_PLANE:
            model.geom_size[geom, :2] = 0.0  # MuJoCo draws a plane of size 0 as infinite
    data = mujoco.MjData(model)
    renderer = make_renderer(model, width, height)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = 1
    camera.distance, camera.elevation, camera.azimuth = 4.0 if env.name != "ant" else 6.0, -20.0, 90.0
    images = []
    try:
        for state in states:
            pipeline = state.pipeline_state if hasattr(state, "pipeline_state") else state
            data.qpos[:], data.qvel[:] = np.asarray(pipeline.q), np.asarray(pipeline.qd)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    return images


def write_frames(images: list, out: str, fps: float, strip: int) -> None:
    from PIL import Image

    tmp = f"{out}.tmp{os.getpid()}{os.path.splitext(out)[1]}"
    if out.endswith(".png"):
        picks = np.linspace(0, len(images) - 1, min(strip, len(images))).round().astype(int)
        Image.fromarray(np.concatenate([images[i] for i in picks], axis=1)).save(tmp)
    elif out.endswith(".gif"):
        pictures = [Image.fromarray(x) for x in images]
        pictures[0].save(tmp, save_all=True, append_images=pictures[1:], duration=int(1000 / fps), loop=0)
    else:
        import imageio.v2 as imageio

        try:  # H.264 in an MP4, which browsers, GitHub and slides play; sizes padded to 16 by the writer
            with imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=7,
                                    macro_block_size=16) as writer:
                for image in images:
                    writer.append_data(image)
        except Exception as err:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise RenderError(f"writing {out} failed ({err}); out=*.gif needs no ffmpeg") from None
    os.replace(tmp, out)


def check_video_writer() -> None:
    """out=*.mp4 writes through imageio's ffmpeg plugin (the `video` extra ships its own ffmpeg):
    checked before any rollout."""
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg
        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as err:
        raise RenderError(f"out=*.mp4 needs imageio and its ffmpeg ({err}): pip install -e '.[video]'; out=*.gif "
                          "needs neither") from None


def check_output(out: str, overwrite: bool = False) -> None:
    """The output's folder exists and can be written, and a file already there is the user's
    unless overwrite=true: checked before any rollout."""
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise RenderError(f"out={out}: the folder {folder} does not exist; create it or choose another out=")
    if not os.access(folder, os.W_OK):
        raise RenderError(f"out={out}: the folder {folder} is not writable; choose another out=")
    if os.path.isdir(out):
        raise RenderError(f"out={out} is a folder; give a file name")
    if os.path.exists(out) and not overwrite:
        raise RenderError(f"out={out} exists; give another out= or overwrite=true to replace it")


def render(settings: RenderConfig) -> str:
    if not settings.out.endswith((".html", ".gif", ".mp4", ".png")):
        raise RenderError(f"out={settings.out!r}: give a file ending in .html, .gif, .mp4 or .png")
    if bool(settings.run_dir) == bool(settings.demos):
        raise RenderError("give either run_dir= (a policy) or demos= (a dataset's trajectory)")
    if min(settings.width, settings.height, settings.frames, settings.episodes) <= 0 or settings.stride < 0:
        raise RenderError("width, height, frames and episodes must be positive and stride >= 0")
    check_output(settings.out, settings.overwrite)
    # what to draw is the user's own input: a wrong folder or file is said before the machine's backend
    if settings.run_dir:
        try:
            run_config(settings.run_dir)
        except PolicyError as err:
            raise RenderError(str(err)) from None
    if settings.demos and not os.path.exists(settings.demos):
        raise RenderError(f"demo file not found: {settings.demos!r}")
    if not settings.out.endswith(".html"):
        check_frames_backend()
    if settings.out.endswith(".mp4"):
        check_video_writer()
    if settings.demos:
        env, states = states_from_demos(settings.demos, settings.env, settings.episode)
    else:
        try:
            env, policy, config = policy_of_run(settings.run_dir, settings.seed, settings.policy)
        except PolicyError as err:
            raise RenderError(str(err)) from None
        if not hasattr(env, "physics_env"):
            raise RenderError(f"env={config.env} has no body to draw")
        states = rollout(env, policy, jax.random.PRNGKey(max(settings.seed, 0)), config.episode_length,
                         settings.episodes)
    if settings.max_steps > 0:
        states = states[:settings.max_steps]
    stride = settings.stride or (math.ceil(len(states) / 150) if settings.out.endswith(".gif") else 1)
    fps = 1.0 / env.physics_env.dt
    if settings.out.endswith((".gif", ".mp4")) and stride > 1:
        states, fps = states[::stride], fps / stride
    if settings.out.endswith(".html"):
        write_html(env, states, settings.out)
    else:
        write_frames(frames_of(env, states, settings.width, settings.height), settings.out, fps, settings.frames)
    return settings.out


def render_final(trainer, history) -> str | None:
    """RUN/final.html, Brax's viewer of a deterministic episode of the first seed's final actor,
    when the run asked for it (render_final=true), finished, and its env has a body to draw; the
    path written, or None. `run` and `td3fg_jax.train` call it after training."""
    config = trainer.config
    if not (config.run.render_final and records.finished(config, history) and hasattr(trainer.env, "physics_env")):
        return None
    # the run's own file: a resumed run that trained further draws its new final policy over it
    out = render(RenderConfig(run_dir=config.run.run_dir, out=os.path.join(config.run.run_dir, layout.FINAL_HTML),
                              overwrite=True))
    if not config.run.quiet:
        print(f"[run] final policy rendered: {out}")
    return out


def choose_gl_backend() -> None:
    """With no display and no MUJOCO_GL, use OSMesa where it is installed. MuJoCo picks its GL backend
    when it is imported, so this runs first, in the command line only."""
    import ctypes.util

    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and ctypes.util.find_library("OSMesa"):
        os.environ["MUJOCO_GL"] = "osmesa"
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def main(argv: list[str]) -> int:
    choose_gl_backend()
    if any(arg in ("help", "--help", "-h") for arg in argv):
        print(__doc__)
        print("Keys:\n" + "\n".join(parser.fields_help(FIELDS)))
        return 0
    status, out = cli.run_job(lambda: render(RenderConfig(**parser.parse_overrides(argv, FIELDS))),
                              (*cli.FAILURES, RenderError, OSError))
    if status == 0:
        print(f"wrote {out}")
    return status


if __name__ == "__main__":
    cli.exit_with(main(sys.argv[1:]))
