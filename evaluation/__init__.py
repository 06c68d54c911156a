"""Evaluation of the safety filters (above ``safeshare_env`` and ``agents`` in the layering):
episode runners, campaigns, the red team, the paper's figures, reports."""
