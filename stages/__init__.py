"""Stage logic of the gnnnav pipeline.

Each module exposes pure functions (``run(config, inputs)`` and helpers) that
return data and never print or exit; the typer commands in ``gnnnav_cli``
validate paths, load configs, call them and write artefacts.
"""
