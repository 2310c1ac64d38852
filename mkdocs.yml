site_name: energympc
site_description: Energy-optimal embedded NMPC for a thrust-vector-controlled drone
docs_dir: docs
strict: true
nav:
  - User guide: index.md
  - Architecture: architecture.md
  - API reference: api.md
  - Supervisor and robustness: supervisor.md
theme:
  name: mkdocs
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
