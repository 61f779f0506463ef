"""Scenarios, runners and drivers that fly the edge core against virtual vehicles."""
