"""Tests of the bench: scenarios, runner, faults, metrics, reports."""
