# The documentation site: `mkdocs build --strict` (warnings are errors), offline.
site_name: ffb
site_description: Combined feedforward/feedback trajectory tracking for UAVs
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false  # no web fonts: the build and the site need no network
  features:
    - navigation.sections

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            heading_level: 2
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true

hooks:
  - docs/_hooks/site.py

exclude_docs: |
  _hooks/
  *.py

# Broken links and anchors are errors under --strict; a page left out of the nav is not
# (it is still built and linked from the pages that name it).
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true

nav:
  - Home: index.md
  - Method:
      - The method: method.md
      - Reproducing the paper: reproduction.md
      - The design library by example: design_api.md
  - Using ffb:
      - The commands: guide.md
      - The companion: companion.md
      - Tracking beyond the paper: tracking.md
      - Real autopilots: autopilot.md
      - Your own vehicle: vehicles.md
      - The SITL plant: sitl_plant.md
      - Telemetry: telemetry.md
      - Robustness campaigns: campaigns.md
      - Hardening: hardening.md
  - Inside:
      - Contracts between the parts: CONTRACTS.md
      - Packages and layers: architecture.md
      - Speed: performance.md
      - Tests and benchmarks: testing.md
  - API reference:
      - companion.design: api/design.md
      - Interfaces and contracts: api/interfaces.md
