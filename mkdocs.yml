# The documentation site: `make docs` builds it with `mkdocs build --strict` into site/.
site_name: ccalib
site_description: Conformal calibration of deep Q-learning agents, as a library and a distributed experiment service
docs_dir: docs
site_dir: site
strict: true
# the hook lives in docs/ but is not a page
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/repo_files.py
  - docs/_hooks/roles.py

theme:
  name: material
  font: false  # system fonts: the site loads nothing from elsewhere
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight

# Every problem with a link is a warning, and --strict turns warnings into a failed build:
# a link to a missing page or file (not_found), to a heading that does not exist (anchors), a
# link MkDocs cannot resolve (unrecognized_links), an absolute /path (absolute_links: it would
# break on the repository host), and a page left out of the nav (omitted_files). Links to
# committed files outside docs/ are served by docs/_hooks/repo_files.py (see there).
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - attr_list
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # some docstrings name two parameters on one line ("a, b: ..."): rendered as
            # written, without a warning per line
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: false
            show_submodules: false
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

nav:
  - Home: README.md
  - Using ccalib:
      - Usage: usage.md
      - Calibrate your own agent: own-agent.md
      - The library: library.md
  - Results:
      - Reproducing the thesis: results/thesis.md
      - Beyond the thesis: results/beyond.md
      - Benchmarks: benchmarks.md
  - Design:
      - Architecture: architecture.md
      - Semantics: semantics.md
      - The thesis protocol: thesis.md
      - The reference protocol: reference-protocol.md
      - Reproducibility across machines: reproducibility.md
  - Operations:
      - Deploying on a cluster: deploy.md
      - Security: security.md
      - Scaling: scaling.md
  - Reference:
      - Experiment and sweep specs: spec.md
      - The results database: store.md
      - API:
          - api/index.md
          - ccalib.envs: api/envs.md
          - ccalib.agents: api/agents.md
          - ccalib.calibration: api/calibration.md
          - ccalib.evaluation: api/evaluation.md
          - ccalib.fit: api/fit.md
          - ccalib.stats: api/stats.md
          - ccalib.plots: api/plots.md
