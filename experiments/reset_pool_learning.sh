#!/usr/bin/env bash
# Does reset_pool=256 (auto-resets draw one of 256 initial states made per seed at the start;
# benchmarks/HISTORY.md row 13) change learning? Exact resets and the pool on the same four seeds,
# everything else equal (experiments/compare_setting.sh gives the settings); results in
# experiments/results/reset_pool_learning.md. Resumable.
# Usage: [STEPS=20000] [OUT_DIR=runs/reset_pool_learning] bash experiments/reset_pool_learning.sh
exec bash "$(dirname "$0")/compare_setting.sh" reset_pool_learning reset_pool reset_pool_ 0 256
