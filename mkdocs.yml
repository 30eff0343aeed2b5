# The documentation site: `mkdocs build --strict` (needs the `docs` extra: pip install -e ".[docs]").
# `mkdocs serve` shows it at http://127.0.0.1:8000 while you edit.
site_name: fjm-gym
site_description: A Gymnasium environment of a disturbed flexible-joint manipulator (Pan et al. 2022), its classic controllers and residual RL
docs_dir: docs
exclude_docs: |
  _griffe_sphinx_roles.py
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

# Result folders written by the commands (docs/paper, docs/benchmark, docs/sweep) are published as they
# are; their markdown tables are shown inside the pages that discuss them, not as pages of their own.
not_in_nav: |
  /paper/*.md
  /benchmark/*.md
  /sweep/*.md
  /hardware/**/*.md
  /core/*.md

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

nav:
  - Home: index.md
  - Install: install.md
  - The environment FJM-v0: env.md
  - Scenarios and specs: scenarios.md
  - Controllers: controllers.md
  - Add a controller: add_controller.md
  - Paper reproduction: paper.md
  - Residual RL: residual.md
  - Compiled core: core.md
  - Architecture: architecture.md
  - Hardware conditions: hardware.md
  - Examples: examples.md
  - Tests and CI: tests.md
  - Changelog: changelog.md
  - API reference:
      - api/index.md
      - Environments: api/envs.md
      - Controllers: api/controllers.md
      - Residual RL: api/residual.md
      - Hardware models: api/hardware.md
      - Runners and tools: api/runners.md
      - Records: api/records.md

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      # --8<-- "CHANGELOG.md" in changelog.md; a missing file is a build error
      base_path: ["."]
      check_paths: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # Static analysis (griffe): nothing is imported, so the API pages build without numba or torch.
          # fjm_agents lives in the folder agents/: griffe finds it through the editable install.
          paths: [.]
          options:
            extensions:
              # :class:`X` roles of the sphinx-style docstrings → links (plain code where X has no API entry)
              - docs/_griffe_sphinx_roles.py:SphinxRoles
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            docstring_options:
              warn_unknown_params: false  # presets add `preset=` through a decorator
