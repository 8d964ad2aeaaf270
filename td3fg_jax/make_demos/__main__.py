"""`python -m td3fg_jax.make_demos env=ant ...`: the demo pipeline's command line (`help` lists the keys)."""
import sys

from td3fg_jax import cli
from td3fg_jax.make_demos import pipeline

cli.exit_with(pipeline.main(sys.argv[1:]))
