"""Accuracy against ground truth: every figure in millimetres."""
