"""Files on disk, all untrusted: atomic writes and folder locks (files), bounded readers (reader),
the run folder's names (layout), orbax checkpoints (checkpoint) and stored jax.export programs
(program_cache)."""
