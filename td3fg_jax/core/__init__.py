"""The algorithm: pure functions and dataclasses, no files. Settings (settings), networks, losses,
the agent's update (agent), the replay buffer, OU noise, the schedules, the jitted BC pretrainer
(bc), the env step with truncation kept apart from termination (envs), the rows a program vmaps
over (rows) and the jitted training chunk and evaluator (program). Imports nothing else of td3fg_jax."""
