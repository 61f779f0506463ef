"""Tests of log replay and log import."""
