"""The README's headline comparison table against the results file it quotes
(experiments/results/reproduction_fast.md, written by `experiments/reproduce.py --recipe fast`):
a number edited by hand, or left behind when a cell runs again, fails here."""
import os
import re

ROOT = os.path.join(os.path.dirname(__file__), "..")
METHODS = {"TD3": "td3", "BC + fine-tune": "bc_finetune", "DDPGfD": "ddpgfd", "TD3fG": "td3fg",
           "TD3fG + generator noise": "td3fg_noise", "IBRL": "ibrl"}
NUMBER = r"-?[\d,]+(?:\.\d+)?"
INTERVAL = re.compile(rf"({NUMBER}) \[({NUMBER}), ({NUMBER})\]")


def numbers(text: str) -> tuple[float, ...] | None:
    match = INTERVAL.search(text)
    return None if match is None else tuple(float(g.replace(",", "")) for g in match.groups())


def results_rows() -> dict:
    """{(env, cell): (final IQM, low, high)} from the results file's per-env tables."""
    rows, env = {}, None
    with open(os.path.join(ROOT, "experiments", "results", "reproduction_fast.md")) as f:
        for line in f:
            heading = re.match(r"## (\w+)$", line.strip())
            if heading:
                env = heading.group(1)
            elif env and line.startswith("| ") and not line.startswith(("| cell", "|---")):
                cells = [c.strip() for c in line.strip().strip("|").split("|")]
                if len(cells) > 6 and numbers(cells[6]):
                    rows[(env, cells[0])] = numbers(cells[6])
    return rows


def test_the_readme_comparison_table_quotes_the_results_file():
    with open(os.path.join(ROOT, "README.md")) as f:
        readme = f.read()
    section = readme.split("\n## Results\n")[1].split("\n## ")[0]
    header = next(line for line in section.splitlines() if line.startswith("| method |"))
    envs = [re.match(r"\w+", c.strip()).group(0) for c in header.strip().strip("|").split("|")[1:]]
    rows, quoted = results_rows(), 0
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] not in METHODS:
            continue
        for env, cell in zip(envs, cells[1:]):
            shown = numbers(cell.replace("**", ""))
            if shown is None:  # a cell still to come (the driver commits its row; the README follows by hand)
                assert cell in ("running", "to run"), (env, cells[0], cell)
                continue
            stored = rows[(env, METHODS[cells[0]])]
            # the README rounds the file's one decimal to whole numbers
            assert all(abs(a - b) <= 0.55 for a, b in zip(shown, stored)), (env, cells[0], shown, stored)
            quoted += 1
    assert quoted >= 12
