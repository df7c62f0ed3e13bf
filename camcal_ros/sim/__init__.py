"""Synthetic scenes: a board rendered exactly through a known camera, moved like a robot would.

- :mod:`.render`     :func:`render_target` (inverse mapping through any lens model, anti-aliased)
- :mod:`.scene`      :class:`Scene`: camera, board, mounting, ground truth
- :mod:`.trajectory` :func:`plan_views`, :func:`build_trajectory`: coverage, dwell, noisy poses
"""
