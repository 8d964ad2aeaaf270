"""Demonstrations and the generator: the demo file format and its checks (demos), the frozen
generator's BC pretraining on them (generator), and the pipeline that makes new datasets
(pipeline, with its PPO expert and parallel rollouts). The shipped datasets are the .npz files here."""
