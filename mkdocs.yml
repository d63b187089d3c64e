site_name: rmpc-env
site_description: >-
  Gymnasium environment for emergency lane changes on slippery roads, APF planning and LMI
  robust MPC controllers, with an honest benchmark.
copyright: Copyright &copy; 2026 the rmpc-env developers (MIT License)
strict: true
# the griffe extension is build code, not a page
exclude_docs: |
  *.py

nav:
  - Home: index.md
  - Environment: env.md
  - Controllers: controllers.md
  - RL baseline: rl.md
  - Benchmark: benchmark.md

theme:
  name: material
  features:
    - navigation.sections
    - toc.follow
    - content.code.copy

markdown_extensions:
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            extensions:
              - docs/griffe_sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 2
