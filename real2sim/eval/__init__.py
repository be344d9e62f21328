"""Evaluation: the paper's metrics on BOP data (real2sim eval)."""
