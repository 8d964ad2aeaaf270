"""NOTES attempt 21: XLA:CPU compile options not tried before, on the update loop alone.

    python benchmarks/xla_cpu_options.py              # writes benchmarks/XLA_CPU_OPTIONS.md
    python benchmarks/xla_cpu_options.py quick=true   # tiny sizes, to check that the code runs

One traced program (100 TD3fG updates at 256-512-256, batch 256, halfcheetah's dimensions, the
loop of run.py's update section) is compiled once per option set, through `compiler_options`,
as the trainer passes its own (`train.chunk_compiler_options`), and the compiled programs are timed
alternately in rounds in this process. The table also counts what each compile made of the
program: YNNPACK library fusions (dots, and with the fusion-type options elementwise ops and
reductions too) and XLA's own loop fusions.
"""
from __future__ import annotations

import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as R  # noqa: E402

Y = "LIBRARY_FUSION_TYPE_"
OPTION_SETS = {
    "(none: the package)": {},
    "prefer_vector_width=512": {"xla_cpu_prefer_vector_width": 512},
    "ynn_fusion_type=DOT,ELTWISE": {"xla_cpu_experimental_ynn_fusion_type": f"{Y}DOT,{Y}ELTWISE"},
    "ynn_fusion_type=DOT,ELTWISE,REDUCE": {"xla_cpu_experimental_ynn_fusion_type": f"{Y}DOT,{Y}ELTWISE,{Y}REDUCE"},
    "xnn_graph_fusion_mode=GREEDY": {"xla_cpu_experimental_xnn_graph_fusion_mode": "XNN_GRAPH_FUSION_MODE_GREEDY"},
    "scheduler_type=MEMORY_OPTIMIZED": {"xla_cpu_scheduler_type": "CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED"},
}


def main(argv):
    quick, out = R.script_options(argv, "XLA_CPU_OPTIONS.md")
    hidden, batch, updates, repeats = ((32, 32), 32, 10, 2) if quick else ((256, 512, 256), 256, 100, 7)
    many, state, flops = R.make_update_loop(hidden, batch, updates)
    lowered = many.lower(state)
    calls, counts = {}, {}
    for name, options in OPTION_SETS.items():
        compiled = lowered.compile(compiler_options=options)
        text = compiled.as_text()
        counts[name] = [len(re.findall(p, text)) for p in ("__ynn_fusion", "kind=kLoop")]
        calls[name] = (lambda c=compiled: c(state), updates)
    rates = R.alternating_rates(calls, repeats)
    base = rates["(none: the package)"]
    lines = [*R.results_header("XLA:CPU compile options on the update loop (NOTES attempt 21)",
                               " ".join(["python benchmarks/xla_cpu_options.py", *argv]), R.machine(), quick),
             f"{updates} TD3fG updates per call at {'-'.join(map(str, hidden))}, batch {batch}, timed alternately in "
             f"{repeats} rounds; medians [min-max]. Each option is prefixed `xla_cpu_` (`experimental_` for the fusion "
             "ones). The last column is, per round, the rate with the option over the rate without.", "",
             "| option | YNNPACK fusions | XLA loop fusions | updates/s | x none |", "|---|---|---|---|---|"]
    for name, r in rates.items():
        ratios = [x / b for x, b in zip(r, base)]
        lines.append(f"| {name} | {' | '.join(map(str, counts[name]))} | {np.median(r):.1f} [{min(r):.1f}-{max(r):.1f}] | "
                     f"{np.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}] |")
    R.write_lines(out, lines)


if __name__ == "__main__":
    main(sys.argv[1:])
