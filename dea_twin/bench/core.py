"""Scenes shared by the benchmarks."""

from __future__ import annotations

from ..model.scene import Scene, load_scene


def scene_for(n: int) -> Scene:
    """N taxels with the nominal per-segment pre-strain (d scales with N), no gravity
    for N > 3: under gravity a long array tips over (docs/PHYSICS.md), which is not a
    timing case."""
    return load_scene(None, taxels=n, prestretch=0.01 * n / 3, gravity=0.0 if n > 3 else 9.81)
