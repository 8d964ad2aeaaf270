"""`python -m td3fg_jax`: the package's commands are its modules; this lists them, without loading JAX.
Given arguments (`python -m td3fg_jax env=ant`), it names the command they were probably meant for
instead of guessing and starting a run of hours."""
from __future__ import annotations

import shlex
import sys

COMMANDS = (
    ("run", "env=ant", "train one method, any number of seeds in one program"),
    ("sweep", "env=halfcheetah T3=2e4,4e4", "a grid over traced settings, each combination's seeds in one program"),
    ("report", "runs/SWEEP_OR_RUN", "IQM, mean, AUC and 95% bootstrap intervals, curves"),
    ("render", "run_dir=runs/RUN out=episode.html", "watch a trained policy (.html, .gif, .mp4, .png)"),
    ("make_demos", "env=hopper out=hopper.npz", "make demonstrations for any env"),
)


def usage() -> str:
    width = max(len(f"python -m td3fg_jax.{name} {example}") for name, example, _ in COMMANDS)
    lines = ["td3fg_jax's commands (each takes key=value arguments; `help` after one lists its keys):"]
    lines += [f"  {f'python -m td3fg_jax.{name} {example}':<{width}}  {what}" for name, example, what in COMMANDS]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if not argv or set(argv) <= {"help", "--help", "-h"}:
        print(usage())
        return 0
    names = {name for name, _, _ in COMMANDS}
    if argv[0] in names:  # `python -m td3fg_jax run env=ant`
        command, rest = argv[0], argv[1:]
    else:
        command, rest = "run", argv
    suggestion = " ".join(["python", "-m", f"td3fg_jax.{command}", *map(shlex.quote, rest)])
    print(f"error: `python -m td3fg_jax` runs nothing itself; did you mean: {suggestion}\n\n{usage()}",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
