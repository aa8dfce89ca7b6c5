# The documentation site: `make docs` (installs the `docs` extra, runs `mkdocs build --strict` into site/).
# Nothing is fetched at build time: no web fonts (font: false), no plugin that needs the network.
site_name: waterflood-cosim
site_description: FMU co-simulation of intelligent layered water injection
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/site.py
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            show_if_no_docstring: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guides:
      - Scenarios and runs: guide/scenarios.md
      - Controllers: guide/controllers.md
      - FMUs and other masters: guide/fmus.md
      - Wave codes: guide/wavecodes.md
      - Sweeps and Dask: guide/sweeps.md
      - Calibration: guide/calibration.md
      - Reproducing the paper: REPRODUCTION.md
  - Examples:
      - examples/index.md
      - Run the paper scenario: examples/paper_scenario.md
      - Your own controller on the plant FMU: examples/own_controller_fmu.md
      - Two MPC tunings: examples/mpc_tunings.md
      - Export and run in libcosim: examples/export_libcosim.md
      - A sweep on Dask: examples/dask_sweep.md
      - A text by wave code: examples/wavecode_message.md
  - Tables:
      - Variables of the FMUs: reference/variables.md
      - Result files and columns: RESULTS.md
  - API reference: []
  - Development:
      - Developing: DEVELOPING.md
      - FMI tools in detail: FMI.md
      - Performance: PERFORMANCE.md
