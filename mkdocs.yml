# The documentation site: `make docs` builds it into site/ with `mkdocs build --strict`;
# tests/test_docs.py builds it the same way, so a broken link, a page left out of the nav or a
# docstring reference that does not resolve fails the test suite.
site_name: discrl
site_description: DISC, PPO and PPO-AMBER for continuous control, in PyTorch (Han & Sung, ICML 2019)
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/weather-night, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/weather-sunny, name: Light mode}

# generated pages and checks: the CLI reference from the argparse parser, the run folder's columns
hooks:
  - docs/hooks.py

# docs/results/notes/: the results page's prose, included into results.md by discrl report --page
exclude_docs: |
  hooks.py
  results/notes/

# docs/results/ holds the report's generated tables, linked from results.md but not pages of the nav
not_in_nav: |
  /results/**/*.md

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

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Train DISC on your own task: tutorials/own-task.md
      - Reproduce a row of Table 1: tutorials/table1.md
      - Compare with the SB3 peers: tutorials/peers.md
  - How-to guides:
      - Resume and move a run: how-to/resume.md
      - Run a sweep: how-to/sweeps.md
      - Tuning DISC on your task: how-to/tune.md
      - Ray cluster and Slurm: how-to/cluster.md
      - Make the report: how-to/report.md
      - Film the policy: how-to/videos.md
      - Track runs in MLflow or W&B: how-to/tracking.md
  - Reference:
      - Command line: reference/cli.md
      - Settings: settings.md
      - Run folder: reference/run-folder.md
      - Checkpoint format: reference/checkpoints.md
      - Refusals, exit statuses, signals: reference/exit-statuses.md
      - Python API: reference/api.md
      - The math: reference/math.md
  - Explanation:
      - The algorithm: explanation/algorithm.md
      - Implementation spec: SPEC.md
      - Architecture: architecture.md
      - Reliability: reliability.md
      - Promises and their tests: promises.md
      - Performance: performance.md
      - Benchmarks: benchmarks.md
      - Peers' speed: peers_speed.md
      - Checkpoint I/O: checkpoint_io.md
      - "Packing an off-policy peer": peer_packing.md
      - Evaluation share: eval_share.md
      - The SB3 peers: peers.md
      - "Peers in discrl's PyTorch: ACKTR": algorithms/acktr.md
      - "Peers in discrl's PyTorch: Trust-PCL": algorithms/trust-pcl.md
      - "Peers in discrl's PyTorch: Soft Q-learning": algorithms/sql.md
      - Cluster details and costs: cluster.md
  - Results: results.md
