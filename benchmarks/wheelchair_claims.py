"""The wheelchair's claims table from a finished run: python benchmarks/wheelchair_claims.py [run_dir]

Reads ``<run_dir>/iterations.csv`` (default ``benchmarks/results/wheelchair``, written by
``python recipes/paper_wheelchair.py``) and writes ``<run_dir>/claims.md``: the paper's navigation claims next to
the run's numbers, with the rule behind each verdict (the recipe writes the same file at the end of a run).
"""

import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

from mmdil_recipes.experiment import read_cell
from mmdil_recipes.navigation import claims_markdown


def main() -> None:
    run = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent / "results" / "wheelchair")
    with (run / "iterations.csv").open() as f:
        rows = [{k: read_cell(v) for k, v in r.items()} for r in csv.DictReader(f)]
    text = claims_markdown(rows)
    (run / "claims.md").write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
