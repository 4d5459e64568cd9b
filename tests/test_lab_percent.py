"""One percent formatter for the lab's tables (summary.md, the experiments note, the study
report): :func:`swarmrt.runtime.lab.experiment.percent`, printing what each module's own
``_pct`` printed, byte for byte."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from swarmrt.runtime.lab import experiment, note, report
from swarmrt.runtime.lab.experiment import percent

LAB = Path(experiment.__file__).parent
VALUES = [None, 0.0, 1.0, 0.5, 0.123456, 0.99949, 0.99951, 1e-9, -0.0123, 0.0005, 0.00049999,
          2 / 3, 0.968, 1.5]


# What the three copies printed before they became one.
def _experiment_pct(x, digits=1):
    return "–" if x is None else f"{x * 100:.{digits}f}%"


def _note_pct(x):
    return "–" if x is None else f"{x * 100:.1f}%"


def _report_pct(x):
    return "–" if x is None else f"{x * 100:.1f}"


@pytest.mark.parametrize("x", VALUES)
def test_percent_prints_what_each_copy_printed(x) -> None:
    assert percent(x) == _experiment_pct(x) == _note_pct(x)
    assert percent(x, unit="") == _report_pct(x)
    for digits in (0, 1, 2, 3):
        assert percent(x, digits) == _experiment_pct(x, digits)


def test_there_is_one_definition_and_every_table_uses_it() -> None:
    defined = {}
    for path in sorted(LAB.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and node.name in ("_pct", "percent"):
                defined.setdefault(node.name, []).append(path.name)
    assert defined == {"percent": ["experiment.py"]}
    assert note.percent is report.percent is percent


def test_the_tables_are_unchanged() -> None:
    """A summary's rows through markdown_summary and the note's table, as before."""
    final = {"mean": 0.123456, "median": 0.5, "q1": 0.0005, "q3": 0.99951, "iqr": 0.99901}
    steps = {"median": None, "reached": 0, "of": 2}
    row = {"n": 2, "final_rate": final, "improvement_points": None,
           "improvement_percent": None, "median_improvement_points": None,
           "mann_whitney_vs_A": None, "steps_to_50": steps, "steps_to_80": steps,
           "efficiency_mean": 1.2e-4, "stalled": 0}
    summary = {"experiment": {"config": "x.toml", "episodes": 2, "seeds": [1000, 1001],
                              "steps": 20},
               "environments": {"A": {"A": row}}}
    text = experiment.markdown_summary(summary)
    assert "| A | A | 2 | 12.3% | 50.0% | 99.9 (0.1%–100.0%) | – | – | – | – |" in text
    assert "| A | A | 2 | 12.3% | 50.0% | 99.9 (0.1%–100.0%) | 0/2 | – (0/2) | – (0/2) |" \
        in note.results_table(summary)[-1]
