"""Command line: `python -m td3fg_jax.run env=ant method=td3fg seeds=8 ...`; `help` lists every key."""
from __future__ import annotations

import sys

if __name__ == "__main__" and not {"help", "--help", "-h", "quiet=true"} & set(sys.argv[1:]):
    print("[run] loading JAX, Brax and MuJoCo ...", flush=True)  # the imports below take seconds: say so first

from td3fg_jax import (
    cli,
    config as C,
    parser,  # noqa: E402
    render,
)
from td3fg_jax.training import config_file, run_folder, trainer as train


def train_and_render(config: C.Config, hparams: C.Hparams):
    """Train (trainer.train), then write RUN/final.html if render_final=true; (trainer, history)."""
    trainer, history = train.train(config, hparams)
    render.render_final(trainer, history)
    return trainer, history


def main(argv: list[str]) -> int:
    asked_for_help = [arg for arg in argv if arg in ("help", "--help", "-h")]
    try:
        overrides = parser.parse_overrides([arg for arg in argv if arg not in asked_for_help])
        if asked_for_help:  # the values this command line would run, and where each comes from
            print(parser.help_text(overrides, config_file.resolve(dict(overrides, quiet=True))))
            return 0
        config, hparams = config_file.resolve(overrides)
    except C.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if overrides.get("method", "auto") == "auto" and not overrides.get("resume") and not config.run.quiet:
        reason = ("demos available" if config.method == "td3fg" else
                  f"no demonstrations ship for env={config.env}; pass demos=FILE for TD3fG")
        print(f"[run] method=auto -> {config.method} ({reason})")
    complete = run_folder.complete_message(config)
    if complete:  # say so before anything is built or compiled
        print(complete)
        return 0
    return cli.run_job(lambda: train_and_render(config, hparams), (*cli.FAILURES, render.RenderError, OSError))[0]


if __name__ == "__main__":
    cli.exit_with(main(sys.argv[1:]))
