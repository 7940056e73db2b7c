"""Plaintext control mathematics: the platoon QP, dual solvers, baseline controller.

The coordinator must never import this package (it holds plaintext models).
"""
