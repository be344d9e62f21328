"""Synthetic RGB-D captures with ground truth."""
