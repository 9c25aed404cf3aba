# The documentation site: `mkdocs build --strict` (.ci/run does), pages in docs/.
site_name: followme
site_description: Predict where a driver goes while following a lead vehicle.
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default
# Everything mkdocs can check inside the site is an error under --strict: links to missing pages
# or anchors, and nav entries that name no page. A page in docs/ not named in nav is still built.
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
exclude_docs: |
  upstream_check.py
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - mkdocs-click
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Data: data.md
      - The track format: tracks.md
      - Reliability and refused inputs: reliability.md
      - The lead's plan: lead-plan.md
      - Scoring and metrics: scoring.md
      - Training on several processes: training.md
      - Embedding a model (ONNX): onnx.md
      - "Route design: whatif": whatif.md
      - "Simulation: simulate": simulate.md
      - "Simulation: realism": realism.md
      - "Simulation: the simulator model": simulator-model.md
      - Figures and analyses: figures.md
      - Writing plugins: plugins.md
  - Reference:
      - Command line: cli.md
      - Python API: api.md
      - Model zoo: model-zoo.md
      - Architecture: architecture.md
  - Releases:
      - Changelog: changelog.md
      - Versions and deprecations: versions.md
  - Studies:
      - studies/index.md
      - studies/2026-12-12-default-and-paper-recipes.md
      - studies/2026-12-15-paper-own-models.md
      - studies/2026-12-15-stgcnn-plan.md
      - studies/2026-12-15-route-follow-and-idm.md
      - studies/2026-12-15-whatif-trust.md
      - studies/2026-12-15-training-speed.md
      - studies/2026-12-15-tracks-pipeline-and-scale.md
      - studies/2026-12-24-whatif-validation.md
      - studies/2026-12-24-kinematics.md
      - studies/2026-12-24-smooth-samples.md
      - studies/2026-12-24-closed-loop-realism.md
