"""viser dashboard."""
