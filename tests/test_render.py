"""Watching a policy: Brax's HTML viewer of a run's deterministic episode, frames from MuJoCo's
renderer where an OpenGL backend exists, and clear errors for what cannot be drawn."""
import os
import subprocess
import sys

import numpy as np
import pytest
from probes import small

from td3fg_jax import render, run

# Heavy: its run fixture (a training run to draw) takes most of a minute, so it starts first.
pytestmark = pytest.mark.heavy

ENV = {**os.environ, "PYTHONPATH": os.getcwd()}


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("render") / "run"
    config, hparams = small("env=inverted_pendulum", "episode_length=60", "eval_every=200", "total_steps=200",
                            "checkpoint_every=200", "warmup_steps=100", "eval_episodes=1", "render_final=true",
                            f"run_dir={folder}")
    run.train_and_render(config, hparams)
    return folder


def test_render_final_and_the_html_viewer(pendulum_run, tmp_path):
    assert "Brax visualizer" in (pendulum_run / "final.html").read_text()
    out = tmp_path / "episode.html"
    render.render(render.RenderConfig(run_dir=str(pendulum_run), out=str(out)))
    assert "Brax visualizer" in out.read_text()


def test_a_file_already_at_out_is_kept_unless_overwrite_is_given(pendulum_run, tmp_path, monkeypatch):
    """The user's file at out= is refused before any rollout, as make_demos refuses one, and left
    as it was; overwrite=true replaces it."""
    out = tmp_path / "episode.html"
    out.write_text("my notes")
    real_rollout = render.rollout

    def no_rollout(*args, **kwargs):
        raise AssertionError("rolled out before checking out=")

    monkeypatch.setattr(render, "rollout", no_rollout)
    with pytest.raises(render.RenderError, match="exists; give another out= or overwrite=true"):
        render.render(render.RenderConfig(run_dir=str(pendulum_run), out=str(out)))
    assert out.read_text() == "my notes"
    monkeypatch.setattr(render, "rollout", real_rollout)
    render.render(render.RenderConfig(run_dir=str(pendulum_run), out=str(out), overwrite=True))
    assert "Brax visualizer" in out.read_text()


def test_frames_show_a_moving_body_or_name_the_missing_opengl(pendulum_run, tmp_path):
    """Through the command line, which picks OSMesa where it is installed: MuJoCo chooses its GL
    backend when imported, so a fresh process is the honest test."""
    out = tmp_path / "strip.png"
    done = subprocess.run([sys.executable, "-m", "td3fg_jax.render", f"run_dir={pendulum_run}", f"out={out}",
                           "frames=3", "width=96", "height=72"], capture_output=True, text=True, env=ENV, timeout=300)
    if done.returncode != 0:
        assert "MUJOCO_GL=osmesa" in done.stderr and "libosmesa6" in done.stderr, done.stderr[-2000:]
        return
    from PIL import Image

    strip = np.asarray(Image.open(out))
    assert strip.shape == (72, 3 * 96, 3)
    first, last = strip[:, :96].astype(int), strip[:, -96:].astype(int)
    assert (strip.sum(axis=-1) > 60).mean() > 0.005  # the cart and pole are drawn (the scene has no floor)
    assert np.abs(first - last).sum(axis=-1).max() > 100 and not np.array_equal(first, last)  # the pole moved


def test_what_cannot_be_rendered_is_one_clear_line(pendulum_run, tmp_path):
    for settings, message in ((dict(run_dir=str(pendulum_run), out="x.avi"), "give a file ending in .html"),
                              (dict(out=str(tmp_path / "n.html")), "either run_dir= .a policy. or demos="),
                              (dict(run_dir=str(pendulum_run), policy="generator", out=str(tmp_path / "g.html")),
                               "has no generator")):
        with pytest.raises(render.RenderError, match=message):
            render.render(render.RenderConfig(**settings))
    done = subprocess.run([sys.executable, "-m", "td3fg_jax.render", f"run_dir={pendulum_run}", "out=x.avi"],
                          capture_output=True, text=True, env=ENV, timeout=300)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and "Traceback" not in done.stderr and len(lines) == 1
    assert lines[0].startswith("error: out='x.avi'")
    shown = subprocess.run([sys.executable, "-m", "td3fg_jax.render", "help"], capture_output=True, text=True, env=ENV)
    assert shown.returncode == 0 and "policy=generator" in shown.stdout


def test_a_missing_backend_and_a_missing_folder_are_reported_before_any_rollout(pendulum_run, tmp_path, monkeypatch):
    import mujoco

    def no_rollout(*args, **kwargs):
        raise AssertionError("rolled out before checking what it needs")

    monkeypatch.setattr(render, "rollout", no_rollout)
    with pytest.raises(render.RenderError, match="does not exist"):
        render.render(render.RenderConfig(run_dir=str(pendulum_run), out=str(tmp_path / "missing" / "e.gif")))

    def no_gl(*args, **kwargs):
        raise RuntimeError("no OpenGL context")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    with pytest.raises(render.RenderError, match="MUJOCO_GL=osmesa"):
        render.render(render.RenderConfig(run_dir=str(pendulum_run), out=str(tmp_path / "e.gif")))
    # the user's own mistake comes first, before what this machine lacks
    with pytest.raises(render.RenderError, match="is not a run folder: it has no config.json"):
        render.render(render.RenderConfig(run_dir=str(tmp_path / "no_run"), out=str(tmp_path / "e.png")))
    with pytest.raises(render.RenderError, match="demo file not found"):
        render.render(render.RenderConfig(demos=str(tmp_path / "none.npz"), out=str(tmp_path / "e.png")))


def test_without_opengl_the_command_prints_one_line_not_glfw_warnings(tmp_path):
    """MuJoCo's GLFW backend warns twice before it fails on a machine without a display; the reasons
    belong in the one error line. Where a backend exists, the frame is simply written."""
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "MUJOCO_GL")}
    out = tmp_path / "demo.png"
    done = subprocess.run([sys.executable, "-m", "td3fg_jax.render", "demos=td3fg_jax/data/ant.npz", f"out={out}", "max_steps=2", "frames=1", "width=32", "height=24"],
                          capture_output=True, text=True, env=env, timeout=300)
    if done.returncode == 0:
        assert out.exists()
        return
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1, done.stderr[-2000:]
    assert lines[0].startswith("error: MuJoCo's renderer found no OpenGL backend") and "GLFWError" not in lines[0]


def test_mp4_needs_the_video_extra_and_says_so_before_any_rollout(pendulum_run, tmp_path, monkeypatch):
    monkeypatch.setattr(render, "rollout", lambda *a, **k: (_ for _ in ()).throw(AssertionError("rolled out")))
    monkeypatch.setattr(render, "check_frames_backend", lambda: None)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if the extra were not installed
    with pytest.raises(render.RenderError, match=r"pip install -e '.\[video\]'"):
        render.render(render.RenderConfig(run_dir=str(pendulum_run), out=str(tmp_path / "e.mp4")))


def test_mp4_frames_are_written_as_h264_with_every_frame(tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    images = [np.full((72, 96, 3), 3 * i, np.uint8) for i in range(40)]
    out = tmp_path / "clip.mp4"
    render.write_frames(images, str(out), fps=20.0, strip=4)
    reader = imageio.get_reader(str(out))
    assert reader.count_frames() == 40 and reader.get_meta_data()["codec"] == "h264"
    assert reader.get_meta_data()["fps"] == 20.0 and not list(tmp_path.glob("*.tmp*"))
