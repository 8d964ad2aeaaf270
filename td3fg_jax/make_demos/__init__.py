"""Making demonstration datasets: train an expert (this project's TD3/SAC or Brax's PPO), keep
snapshots, roll out a mix of qualities, and write the dataset (the format is td3fg_jax.data.demos).

`python -m td3fg_jax.make_demos env=ant ...` runs the pipeline.
"""
