"""Command line: `python -m td3fg_jax.run env=ant method=td3fg seeds=8 ...`; `help` lists every key."""
from __future__ import annotations

import signal
import sys

from td3fg_jax.config import ConfigError, help_text, parse_overrides, resolve


def stop_on_sigterm(number, frame):
    """SIGTERM stops a run the way Ctrl-C does: the checkpoint being written is finished first, and one
    line says what was saved and how to resume."""
    raise KeyboardInterrupt


def main(argv: list[str]) -> int:
    if any(arg in ("help", "--help", "-h") for arg in argv):
        print(help_text())
        return 0
    try:
        overrides = parse_overrides(argv)
        config, hparams = resolve(overrides)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if overrides.get("method", "auto") == "auto" and not overrides.get("resume") and not config.quiet:
        reason = ("demos available" if config.method == "td3fg" else
                  f"no demonstrations ship for env={config.env}; pass demos=FILE for TD3fG")
        print(f"[run] method=auto -> {config.method} ({reason})")
    from td3fg_jax import train  # heavy imports only after the arguments are known to be good
    from td3fg_jax.checkpoint import CheckpointError
    from td3fg_jax.demos import DemoError

    signal.signal(signal.SIGTERM, stop_on_sigterm)
    try:
        train.train(config, hparams)
    except (ConfigError, DemoError, CheckpointError, train.TrainingDiverged, train.RunIOError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except train.Interrupted as err:
        print(f"\n{err}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
