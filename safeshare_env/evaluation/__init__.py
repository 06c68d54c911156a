"""Evaluation: episode runners, the paper's figures, reports."""
