"""Procedural synthetic indoor scenes rendered along random paths (see ``tools/make_synthetic.py``).

``generate_split(output, split, scenes, episodes_per_scene, frames_per_episode, size, seed)`` writes a split;
``build_scene`` / ``Renderer`` / ``sample_episode`` are the pieces (scene.py, render.py, paths.py).
"""
from .generate import generate_split, render_episode, scene_id_for  # noqa: F401
