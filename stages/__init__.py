"""Stage logic of the gnnnav pipeline, in packages that import only those below them
(README, Layout): geometry, artefacts, scenes, sim, nn, policies, exec, learn, evaluate.

Stage functions return data and never print or exit; the typer commands in
``gnnnav_cli`` validate paths, load configs, call them and write artefacts.
"""
