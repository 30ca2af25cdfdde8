site_name: pspm
site_description: Passive set-position modulation (PSPM) for teleoperation and haptics over imperfect networks
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - PSPM in one page: pspm.md
  - Scenarios: scenarios.md
  - Config reference: config.md
  - The run directory: run-directory.md
  - Teleoperation over a network and security: network.md
  - Haptics: haptics.md
  - MuJoCo scenes: mujoco.md
  - Comparing methods: compare.md
  - Sweeps and Dask: sweeps.md
  - The live dashboard: dashboard.md
  - Performance: performance.md
  - The Python API: python-api.md
  - API reference: reference/api.md
  - Developing: developing.md
  - Changelog: changelog.md
# a broken link or anchor, a page left out of the nav: a warning, and --strict fails on it
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
hooks:
  - tools/docs/hooks.py
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
