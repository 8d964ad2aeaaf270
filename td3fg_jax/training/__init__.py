"""The impure outer loop: the run folder and its lock (run_folder), its config.json and a resume's
reading of it (config_file), what a run records (records) and prints (progress_log), the machine's resources
(resources), the ways a run stops early (errors) and the Trainer that drives the jitted chunks
between evaluations, logging and checkpoints (trainer)."""
