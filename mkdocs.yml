site_name: vmenv + calibration
site_description: Heterogeneous 2D vertex-model engine, Gymnasium environments and gauge-aware Bayesian calibration
docs_dir: docs
theme:
  name: mkdocs
  navigation_depth: 3
strict: true
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
  make_figures.py
validation:
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Physics: physics.md
  - Engine: engine.md
  - Data in and out: data.md
  - Command line: cli.md
  - Environments: environments.md
  - Calibration: calibration.md
  - How-tos:
      - Fit your own data: howto/fit-your-data.md
      - Write and test an energy term: howto/energy-term.md
      - Run on a dask cluster: howto/dask.md
      - Check a calibration with SBC: howto/sbc.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
