"""Command-line entry points (``evaluate``)."""
