"""`python -m hil.benchmarks --only SUITE` re-measures one suite and keeps the others' sections."""

from __future__ import annotations

from hil.benchmarks import Row, render

PREVIOUS = """# Benchmarks

old header

## simulation

Measured yesterday.

| what | measured | compared with (same run) | aim |
|---|---|---|---|
| rtf | 63x | bare 368x | >= 50x |

## detector

Measured yesterday.

| what | measured | compared with (same run) | aim |
|---|---|---|---|
| fps | 10 | torch 5 | >= 30 |
"""


def test_a_suite_run_alone_replaces_its_section_and_keeps_the_others() -> None:
    text = render({"detector": [Row("fps", "95", "torch 20", ">= 30")]}, PREVIOUS)
    assert "| rtf | 63x | bare 368x | >= 50x |" in text and "Measured yesterday." in text
    assert "| fps | 95 | torch 20 | >= 30 |" in text and "| fps | 10 |" not in text
    assert text.index("## simulation") < text.index("## detector")  # the suites' own order
    assert text.count("## detector") == 1 and "old header" not in text


def test_without_a_previous_file_only_the_suites_run_appear() -> None:
    text = render({"simulation": [Row("rtf", "50x", "bare 300x", ">= 50x")]})
    assert "## simulation" in text and "## detector" not in text and "Measured " in text
