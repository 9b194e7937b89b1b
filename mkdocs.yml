# `make docs` builds these pages into site/ (mkdocs build --strict: a warning or a broken link fails).
site_name: gnnnav
site_description: Decentralized, unlabeled multi-robot navigation among obstacles with graph neural networks
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.highlight
  - pymdownx.superfences
nav:
  - Overview: index.md
  - Pipeline: pipeline.md
  - Python API and environments: api.md
  - Failure model: failure-model.md
  - The learner: learner.md
  - Evaluation: evaluation.md
  - End-to-end mode: end-to-end.md
  - Scale-out: scale.md
  - Car-like robots: cars.md
  - Looking at an episode: viewer.md
  - Generalization benchmark: generalization.md
  - Benchmark maps and instances: benchmark-maps.md
  - Artefact files: artefacts.md
  - Layout: layout.md
  - Experiments: experiments.md
validation:
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
