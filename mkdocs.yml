# The flexarm documentation site: `pip install -e ".[docs]"`, then `mkdocs build --strict`
# (the test suite runs that build, tests/test_docs.py) or `mkdocs serve` to read it locally.
site_name: flexarm
site_description: Simulator of a two-degrees-of-freedom flexible-joint industrial manipulator with a tool accelerometer
docs_dir: docs
strict: true
# Pages are relative links between the docs/*.md files; every one of them must resolve.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
# The figure and measurement scripts and the build hook live beside the pages but are not pages.
exclude_docs: |
  *.py
theme:
  name: material
  # the system's fonts, not Google's: the site works offline (math: MathML drawn at build time, docs/hooks.py)
  font: false
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - The model: model.md
  - Command line: cli.md
  - File formats: formats.md
  - Batch studies: batch.md
  - Estimators and scoring: estimators.md
  - Controllers: controllers.md
  - Errors: errors.md
  - API reference: api.md
hooks:
  - docs/hooks.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  # Math: `$...$` inline and ```math fences, the two forms that GitHub renders too; rendered to
  # MathML at build time (docs/hooks.py), so the site needs no script from the network.
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences:
      custom_fences:
        - name: math
          class: arithmatex
          format: !!python/object/apply:pymdownx.arithmatex.arithmatex_fenced_format
            kwds:
              mode: generic
              tag: div
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            filters: public
            members_order: source
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            line_length: 88
            merge_init_into_class: true
            heading_level: 2
