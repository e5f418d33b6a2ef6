# The documentation site: pip install ".[docs]" && mkdocs build --strict (writes site/).
site_name: warpsheet
site_description: Thin elastic sheets in viscous flow, simulated with NVIDIA Warp
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Using warpsheet:
      - Commands: commands.md
      - Scenes: scenes.md
      - Meshes: meshes.md
      - Shapes: shapes.md
      - Python API: api.md
  - The physics and the study:
      - Study against engine: study-vs-engine.md
      - Reproducing the study: reproduction.md
      - Stability: stability.md
      - Continuation: continuation.md
      - Viscosity: viscosity.md
  - Engineering:
      - Accuracy: accuracy.md
      - Performance: performance.md
      - Faults and restart: faults.md
      - Security: security.md
      - Architecture: architecture.md

# Pages below docs/ that the nav leaves out (data notes linked from the pages above).
not_in_nav: |
  continuation/*.md
  meshes/*.md
  stability/**/*.md

# The pages link to the README and to source files beside docs/, which the site does not
# hold: those links are reported, not failed; links within docs/ must resolve.
validation:
  links:
    not_found: info
    anchors: warn
    unrecognized_links: info

markdown_extensions:
  - tables
  - toc:
      permalink: true
      # GitHub's heading anchors (spaces to hyphens, none merged), which the pages' links use
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
  - admonition
  - attr_list
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            docstring_style: google
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
