"""Evaluation on model bundles (never torch): the metrics table and template-space pictures."""
