"""Closed-loop simulation: the compiled kernel, runners and recordings."""
