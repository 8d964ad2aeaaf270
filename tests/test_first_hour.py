"""What a new user meets first: recipes, keys derived from the ones given (with a notice), a finished
run that says so, and no MuJoCo noise on stderr or in the working folder."""
import os

import numpy as np
import pytest
from probes import small

from td3fg_jax import config as C, parser, run
from td3fg_jax.core import envs
from td3fg_jax.training import trainer as train


def resolve(*args):
    return parser.resolve(parser.parse_overrides(list(args)))


def test_the_fast_recipe_sets_its_rates_and_scales_the_schedules_to_the_run():
    config, hparams = resolve("recipe=fast", "env=halfcheetah", "total_steps=50000")
    assert (config.actor_hidden, config.critic_hidden, hparams.actor_lr, hparams.critic_lr, hparams.tau,
            hparams.weight_decay, config.normalize_obs) == ((256, 256), (256, 256), 1e-3, 1e-3, 0.005, 0.0, True)
    assert (hparams.T1, hparams.T2, hparams.T3) == (40_000, 20_000, 20_000)
    _, given = resolve("recipe=fast", "env=halfcheetah", "T3=1e4", "actor_lr=5e-4")
    assert (given.T3, given.actor_lr, given.T1) == (1e4, 5e-4, 80_000)  # explicit keys win
    paper, paper_hparams = resolve("recipe=paper")
    assert (paper.actor_hidden, paper_hparams.actor_lr, paper_hparams.T1) == ((256, 512, 256), 1e-4, 6e5)
    quick, quick_hparams = resolve("recipe=quick")
    assert (quick.run.total_steps, quick.eval_every, quick.actor_hidden, quick_hparams.T3) == (30_000, 3000, (256, 256), 12_000)
    rlpd, rlpd_hparams = resolve("recipe=fast", "method=rlpd_cpu")
    assert rlpd.warmup_steps == 5000 and rlpd_hparams.tau == 0.005  # the method's own settings win over the recipe


def test_fast_is_the_default_and_takes_its_per_env_values_on_walker2d_and_ant():
    """recipe=fast's common values came from halfcheetah; on walker2d and ant it uses the values
    measured there (RECIPE_ENV_VALUES: Adam 3e-4, raw observations, Gaussian exploration kept all
    run). Explicit keys still win, and the paper recipe is the same on every env."""
    default, _ = resolve("env=walker2d")
    assert default.recipe == "fast" and default.run.total_steps == 100_000
    for env, sigma in (("walker2d", 0.3), ("ant", 0.1)):
        config, hparams = resolve(f"env={env}", "total_steps=50000")
        assert (hparams.actor_lr, hparams.critic_lr, config.normalize_obs, hparams.ou_theta, hparams.ou_dt,
                hparams.ou_sigma, hparams.target_noise, hparams.target_noise_clip) == \
            (3e-4, 3e-4, False, 1.0, 1.0, sigma, 0.2, 0.5)
        # the exploration weight never decays; the generator and BC schedules still scale to the run
        assert (hparams.T1, hparams.T2, hparams.T3) == (1e9, 20_000, 20_000)
        assert config.actor_hidden == (256, 256) and hparams.tau == 0.005  # the common values stay
        config, hparams = resolve(f"env={env}", "recipe=quick")
        assert hparams.actor_lr == 3e-4 and config.run.total_steps == 30_000
        config, hparams = resolve(f"env={env}", "actor_lr=1e-3", "normalize_obs=true", "T1=5000")
        assert (hparams.actor_lr, config.normalize_obs, hparams.T1) == (1e-3, True, 5000)
    paper = [resolve(f"env={env}", "recipe=paper") for env in ("halfcheetah", "walker2d", "ant")]
    assert all(c.normalize_obs is False and h.actor_lr == 1e-4 and h.ou_theta == 0.15 and h.T1 == 6e5
               for c, h in paper)
    cheetah, cheetah_hparams = resolve("env=halfcheetah")
    assert cheetah.normalize_obs and cheetah_hparams.actor_lr == 1e-3 and cheetah_hparams.ou_theta == 0.15


def test_a_small_run_derives_its_coupled_keys_with_one_notice(capsys):
    config, _ = resolve("total_steps=12345", "bc_steps=2500")
    notice = capsys.readouterr().out
    assert config.run.total_steps % config.eval_every == 0 and config.eval_every == 4115
    assert config.run.checkpoint_every % config.eval_every == 0
    assert config.bc_steps % config.bc_chunk == 0 and config.bc_chunk == 500
    assert notice.count("\n") == 1 and notice.startswith("[config] ")
    assert "eval_every=4115" in notice and "was 5000" in notice and "bc_chunk=500" in notice
    config, _ = resolve("total_steps=1000")
    assert (config.eval_every, config.warmup_steps) == (1000, 100)
    config, _ = resolve("total_steps=3000", "num_envs=4")
    assert config.eval_every % 4 == 0 and 3000 % config.eval_every == 0


def test_keys_given_explicitly_are_never_changed_and_the_refusal_names_the_value():
    with pytest.raises(C.ConfigError, match="total_steps=1000 must be a multiple of eval_every=300"):
        resolve("total_steps=1000", "eval_every=300")
    with pytest.raises(C.ConfigError, match="warmup_steps=2000 is more than total_steps=1000"):
        resolve("total_steps=1000", "eval_every=500", "warmup_steps=2000")
    with pytest.raises(C.ConfigError, match="bc_steps=2500 must be a multiple of bc_chunk=1000"):
        resolve("bc_steps=2500", "bc_chunk=1000")


def test_quiet_runs_print_no_notice(capsys):
    resolve("total_steps=1000", "quiet=true")
    assert capsys.readouterr().out == ""


def test_resuming_a_finished_run_says_it_is_complete_and_how_to_extend_it(tmp_path, capsys):
    folder = tmp_path / "run"
    config, hparams = small(f"run_dir={folder}", "total_steps=400", "checkpoint_every=200")
    train.train(config, hparams)
    capsys.readouterr()
    code = run.main([f"run_dir={folder}", "resume=true"])
    out = capsys.readouterr().out
    assert code == 0
    assert "is complete: 400 of total_steps=400" in out and "total_steps=800" in out


def test_halfcheetah_loads_without_mujoco_warnings_on_stderr_or_a_log_file(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    env = envs.make("halfcheetah")
    assert env.observation_size == 17
    assert "settotalmass" not in capfd.readouterr().err
    assert not os.path.exists(tmp_path / "MUJOCO_LOG.TXT")


def test_progress_is_plain_lines_off_a_terminal_and_the_first_eta_waits_for_a_steady_chunk():
    import io

    import numpy as np

    from td3fg_jax.training import progress_log

    stream = io.StringIO()
    with progress_log.progress_bar(1000, 0, quiet=False, stream=stream) as advance:
        advance(500, 123.0)
    assert stream.getvalue() == ""  # no bar, no escape codes: the log lines alone
    config, _ = parser.resolve(parser.parse_overrides(["total_steps=20000", "eval_every=5000", "quiet=true"]))
    returns, metrics = np.zeros((1, 2)), {name: np.zeros(1) for name in ("critic_loss", "alpha", "beta", "gamma", "delta")}
    first = progress_log.progress_line(config, 5000, [90.0], returns, metrics)
    assert "ETA after the next chunk" in first and "(1 run)" in first
    assert "| eval 0.0 |" in first and "±" not in first  # one seed has no spread to show
    spread = progress_log.progress_line(config, 5000, [90.0], np.array([[1.0, 3.0], [5.0, 7.0]]), metrics)
    assert "| eval 4.0 (± 2.0 over seeds) |" in spread  # the spread of the seeds' means, labelled
    later = progress_log.progress_line(config, 10000, [90.0, 10.0], np.zeros((2, 2)), metrics)
    assert "ETA 0m20s" in later  # two chunks left at the steady 10 s, the compiling 90 s left out
    assert "1,000 env-steps/s over 2 runs (500 each)" in later  # the total, and what one run gets


def test_the_step0_evaluation_plays_generator_eval_episodes_for_the_actor_and_the_generator(pointmass_demos):
    path = pointmass_demos
    config, hparams = small("method=td3fg", f"demos={path}", "generator_eval_episodes=7")  # eval_episodes=2
    trainer = train.Trainer.build(config, hparams)
    generator, actor = trainer.step0_returns(of_generator=True), trainer.step0_returns()
    assert generator.shape == actor.shape == (1, 8)  # 4 calls of 2 episodes
    assert len(set(generator[0].tolist())) > 2  # different episodes, not one repeated


def test_the_generators_pretraining_first_says_what_it_learns_from(pointmass_demos):
    """Before its step counter, one line names the BC run: steps, batch, how many demo transitions
    and from which file (the shipped ones are named by env)."""
    lines = []
    config, hparams = small("method=td3fg", f"demos={pointmass_demos}", "seeds=2", "gen_trajectories=0",
                            "gen_transitions=0")
    train.Trainer.build(config, hparams, log=lines.append)
    bc_lines = [line for line in lines if line.startswith("[bc]")]
    from td3fg_jax.data import demos as demo_io
    transitions = len(demo_io.load(pointmass_demos).observations)
    assert bc_lines[0] == (f"[bc] pretraining the generators (behaviour cloning, {config.bc_steps:,} steps of "
                           f"{config.bc_batch_size}) on {transitions:,} demo transitions per seed from "
                           f"{pointmass_demos}; frozen from then on")
    assert bc_lines[1].startswith("[bc] step ")


def test_a_finished_run_ends_with_its_result_and_where_to_look():
    """The last lines: final and best evaluation, the generator's return, training minutes (the
    chunks' wall_s, evaluation excluded), and the curve, metrics and viewer command; nothing for a
    run that stopped before total_steps."""
    import numpy as np

    from td3fg_jax.training import records

    config, _ = parser.resolve(parser.parse_overrides(["total_steps=20000", "eval_every=10000", "run_dir=runs/x", "quiet=true"]))
    entry = lambda steps, returns, wall, **extra: dict(env_steps=np.full(len(returns), steps),
                                                       eval_return=np.array(returns), wall_s=np.full(len(returns), wall),
                                                       **extra)
    one = [entry(0, [5.0], 0.0, generator_return=np.array([900.0])), entry(10000, [700.0], 90.0),
           entry(20000, [650.0], 30.0)]
    first, where = records.closing_lines(config, one)
    assert first == ("[run] finished 20,000 env steps in 2.0 training minutes: final evaluation 650 (best 700, "
                     "at 10,000 env steps); the generator scored 900")
    assert where == ("[run] curve: runs/x/curve.png; per-evaluation metrics: runs/x/metrics/seed_0.csv; watch the "
                     "policy: python -m td3fg_jax.render run_dir=runs/x out=episode.html")
    assert records.closing_lines(config, one[:2]) == []
    config, _ = parser.resolve(parser.parse_overrides(["total_steps=20000", "eval_every=10000", "seeds=2", "quiet=true"]))
    two = [entry(0, [5.0, 6.0], 0.0), entry(10000, [700.0, 100.0], 60.0), entry(20000, [650.0, 300.0], 60.0)]
    first, where = records.closing_lines(config, two)
    assert "final evaluation 300 to 650 over 2 seeds (mean 475; best 300 to 700)" in first and "generator" not in first
    assert "seed_<n>.csv" in where


def test_a_sweeps_progress_names_its_best_and_worst_combination_instead_of_averaging():
    import numpy as np

    from td3fg_jax.training import progress_log, records

    config, _ = parser.resolve(parser.parse_overrides(["total_steps=20000", "eval_every=5000", "quiet=true"]))
    folders = [records.OutputFolder(f"/sweep/T1={t}", config, rows, rows) for t, rows in (("300", (0, 1)), ("900", (2, 3)))]
    returns = np.array([[10.0, 10.0], [20.0, 20.0], [300.0, 300.0], [500.0, 500.0]])
    line = progress_log.progress_line(config, 10000, [90.0, 10.0], returns, {}, folders)
    assert "best T1=900 400.0, worst T1=300 15.0" in line and "2 combinations" in line


def tiny_keywords(demos: str, run_dir: str) -> str:
    """Python keyword arguments for a TD3fG run of seconds on pointmass: what the examples below run
    in place of their own sizes."""
    return (f'env="pointmass", method="td3fg", demos={demos!r}, seeds=2, actor_hidden=(16, 16), '
            'critic_hidden=(16, 16), generator_hidden=(16, 16), batch_size=32, episode_length=50, eval_every=200, '
            'total_steps=400, checkpoint_every=200, warmup_steps=100, eval_episodes=2, buffer_size=1000, '
            f'bc_steps=200, bc_chunk=100, quiet=True, run_dir={run_dir!r}')


@pytest.mark.heavy
def test_the_quickstart_notebook_runs_top_to_bottom(tmp_path, monkeypatch, pointmass_demos):
    """experiments/quickstart.ipynb, every code cell in order, with its settings cell swapped for a
    tiny TD3fG run on the cheap pointmass and IPython's display stubbed: the API it shows (train,
    history.table, load_policy, episode_returns, render) keeps working. Pointmass has no body, so
    the render cell must get as far as drawing (settings checked, the actor loaded from the run)
    and stop there with RenderError's one line; drawing itself is test_render's (an MJX env there
    cost this test three quarters of its time)."""
    import json
    import sys
    import types

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401  (before the stub below: pyplot looks for a real IPython on import)

    notebook = json.load(open(os.path.join(os.path.dirname(__file__), "..", "experiments", "quickstart.ipynb")))
    code = ["".join(cell["source"]) for cell in notebook["cells"] if cell["cell_type"] == "code"]
    assert code[0].lstrip("# \n").startswith("What to train") and "settings = dict(" in code[0]
    shown = []
    display = types.SimpleNamespace(HTML=lambda text: text, display=shown.append)
    monkeypatch.setitem(sys.modules, "IPython", types.SimpleNamespace(display=display, get_ipython=lambda: None, version_info=(9, 0)))
    monkeypatch.setitem(sys.modules, "IPython.display", display)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    namespace = {}
    tiny = f'settings = dict({tiny_keywords(pointmass_demos, "runs/notebook_quick")})'
    *cells, render_cell = [tiny, *code[1:]]
    for source in cells:
        exec(compile(source, "quickstart.ipynb", "exec"), namespace)
    assert list(namespace["returns"].columns) == [0, 1] and len(namespace["returns"]) == 3
    assert np.isfinite(namespace["generator"])  # the generator's line: TD3fG's step-0 row
    assert "render.render(" in render_cell and "display(HTML(" in render_cell
    from td3fg_jax.render import RenderError

    with pytest.raises(RenderError, match="env=pointmass has no body to draw"):
        exec(compile(render_cell, "quickstart.ipynb", "exec"), namespace)
    assert shown == []


@pytest.mark.heavy
def test_the_readmes_python_example_runs_as_written_but_for_its_size(tmp_path, monkeypatch, pointmass_demos):
    """The README's "From Python" block, its train() call swapped for a tiny pointmass run: every
    name it uses is imported or defined in it, and train, history.table, load_policy, the raw env's
    reset, policy(obs) and episode_returns keep the shapes it promises."""
    import re

    import matplotlib

    matplotlib.use("Agg")
    readme = open(os.path.join(os.path.dirname(__file__), "..", "README.md")).read()
    found = re.search(r"From Python, with the same keys:\n\n```python\n(.*?)```", readme, re.S)
    assert found, ("README.md no longer has the line 'From Python, with the same keys:' followed by a "
                   "```python block; this test runs that block, so update the pattern with the README")
    block = found.group(1)
    call = 'td3fg_jax.train(env="halfcheetah", recipe="quick", seeds=2)'
    assert block.count(call) == 1, f"the README's Python example should call {call} exactly once"
    tiny = f'td3fg_jax.train({tiny_keywords(pointmass_demos, "runs/readme")})'
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    namespace = {}
    exec(compile(block.replace(call, tiny), "README.md", "exec"), namespace)
    assert sorted(set(namespace["table"]["seed"])) == [0, 1]
    assert namespace["action"].shape == (namespace["env"].action_size,)
    assert np.asarray(namespace["returns"]).shape == (5,) and np.all(np.isfinite(namespace["returns"]))


def test_python_m_td3fg_jax_lists_the_commands_and_names_the_one_meant_without_loading_jax():
    """`python -m td3fg_jax env=ant` is a new user's first guess: it must not start a run of hours, nor
    say only "No module named td3fg_jax.__main__"."""
    import importlib.util
    import subprocess
    import sys

    from td3fg_jax import __main__ as entry

    for name, _, _ in entry.COMMANDS:  # every listed command is a module that runs
        spec = importlib.util.find_spec(f"td3fg_jax.{name}")
        assert spec is not None and (spec.submodule_search_locations is None
                                     or importlib.util.find_spec(f"td3fg_jax.{name}.__main__")), name
    probe = "import sys, runpy; sys.argv = ['td3fg_jax', *sys.argv[1:]]\n" \
            "try: runpy.run_module('td3fg_jax', run_name='__main__')\n" \
            "except SystemExit as stop: print('jax' in sys.modules, stop.code)"
    listed = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert "python -m td3fg_jax.make_demos" in listed.stdout and listed.stdout.strip().endswith("False 0")
    meant = subprocess.run([sys.executable, "-c", probe, "env=ant", "x=a b"], capture_output=True, text=True, timeout=60)
    assert meant.stdout.strip() == "False 2"
    assert "did you mean: python -m td3fg_jax.run env=ant 'x=a b'" in meant.stderr
    swept = subprocess.run([sys.executable, "-m", "td3fg_jax", "sweep", "env=ant"], capture_output=True, text=True,
                           timeout=60)
    assert swept.returncode == 2 and "did you mean: python -m td3fg_jax.sweep env=ant\n" in swept.stderr
