"""Benchmarks: measured, never quoted from memory. ``dea-twin bench`` runs them."""
