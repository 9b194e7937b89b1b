"""Evaluation: policies compared on the same instances (``evaluate``), metrics, the Markdown
report, pictures (``render``) and ``inspect``."""
