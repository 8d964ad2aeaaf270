#!/usr/bin/env bash
# Does matmul_dtype=bfloat16 (bf16 matmul operands, f32 accumulation and gradients;
# benchmarks/HISTORY.md row 1 and 16) change learning? f32 and bf16 on the same four seeds,
# everything else equal (experiments/compare_setting.sh gives the settings); results in
# experiments/results/bf16_learning.md. Resumable.
# Usage: [STEPS=20000] [OUT_DIR=runs/bf16_learning] bash experiments/bf16_learning.sh
exec bash "$(dirname "$0")/compare_setting.sh" bf16_learning matmul_dtype "" float32 bfloat16
