"""Session fixtures for the closed-loop tests (the harness lives in harness.py)."""

from harness import paper2d_r300, urban  # noqa: F401  (pytest fixtures)
