"""Evaluation: localize query sets with known positions, measure, store, compare."""
