# The reference documentation: docs/*.md and an API reference from the docstrings (mkdocstrings).
# Built by scripts/docs.sh and by tests/test_docs.py with --strict: a warning is an error.
site_name: pneuseal-mj
docs_dir: docs
site_dir: out/site
use_directory_urls: false
theme:
  name: mkdocs
not_in_nav: |
  figures/
exclude_docs: |
  sweeps/
nav:
  - Home: index.md
  - Command line: CLI.md
  - Python: PYTHON.md
  - Architecture: ARCHITECTURE.md
  - The model: MODEL.md
  - Reproduction: REPRODUCTION.md
  - Rerun: RERUN.md
  - Sweeps: SWEEP.md
  - Batches: BATCH.md
  - Environments: ENVS.md
  - Several joints: MULTIJOINT.md
  - Scheduled beta_bar: FIT.md
  - Benchmarks: BENCHMARKS.md
  - API reference:
      - Support: api/support.md
      - Physics: api/physics.md
      - Controllers: api/controllers.md
      - Model and callback: api/model.md
      - Plants: api/plants.md
      - The loop: api/loop.md
      - Applications: api/applications.md
      - Studies: api/studies.md
validation:
  links:
    not_found: warn
    anchors: warn
plugins:
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            docstring_style: google
            filters: ["!^_"]
            heading_level: 2
