# The documentation site: `pip install -e ".[docs]"`, then `mkdocs build --strict` (CI) or
# `mkdocs serve`. Builds offline: no plugin downloads anything. Why MkDocs:
# docs/decisions/2026-12-24-docs-tool.md
site_name: arnac_torch
site_description: Neural adaptive control of robot arms in PyTorch (ARNAC, CTC, PD, NNBC)
repo_name: arnac_torch
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false            # no web fonts: the site works without a network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

# A decision record is a row of decisions/index.md, not a nav entry (tests/test_docs_site.py)
not_in_nav: |
  decisions/2*.md
  results/*/results.md
  results/*/summary.md

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - scripts/griffe_doctest.py:DoctestFences
            docstring_style: google      # Args:/Returns: sections; the rest is prose
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
              returns_named_value: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            show_if_no_docstring: false
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The model: model.md
  - Guides:
      - Your robot (URDF): guides/robots.md
      - Stiff robots and substeps: guides/stiff-robots.md
      - Changing gains: guides/gains.md
      - Checkpoints and your own loop: guides/checkpoints.md
      - Deploy to C++ and a real arm: guides/deploy-cpp.md
      - MuJoCo and the robot's limits: guides/mujoco.md
      - Optimisers: guides/optimisers.md
      - Tuning every controller's gains: guides/tuning.md
      - Sweeps on Ray: guides/sweeps.md
      - Sim-to-real and margins: guides/sim-to-real.md
      - TensorBoard: guides/tensorboard.md
      - Writing your own controller: guides/own-controller.md
  - Results:
      - Overview: results/index.md
      - The paper's experiment: results/paper.md
      - Ablation: results/ablation.md
      - Panda (7 joints): results/panda.md
      - Optimisers at equal budget: results/optimisers.md
      - Tuned gains: results/tuned.md
      - Robustness sweep: results/robustness.md
      - Sim-to-real study: results/robust.md
      - Sim-to-sim (MuJoCo): results/sim2sim.md
  - Performance: performance.md
  - Reference:
      - metrics.json: reference/metrics.md
      - API overview: reference/api/index.md
      - Public API: reference/api/public.md
      - robots: reference/api/robots.md
      - plants: reference/api/plants.md
      - sim: reference/api/sim.md
      - controllers: reference/api/controllers.md
      - optim: reference/api/optim.md
      - pipeline: reference/api/pipeline.md
      - deploy: reference/api/deploy.md
      - report: reference/api/report.md
  - Decisions: decisions/index.md
