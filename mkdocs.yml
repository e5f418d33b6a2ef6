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
  - Getting started: getting-started.md
  - Physics and units: physics.md
  - Scene reference: scene-reference.md
  - Tutorials:
      - A scene file: tutorials/scene-file.md
      - A Python driver: tutorials/python-driver.md
      - A sweep: tutorials/sweep.md
      - Stability: tutorials/stability.md
      - Steady states and continuation: tutorials/continuation.md
      - On a GPU: tutorials/gpu.md
      - Mesh files: tutorials/mesh-files.md
  - How-tos:
      - Resume a run: howto/resume.md
      - ParaView and Blender: howto/paraview-blender.md
      - Checkpoints on a cluster: howto/cluster.md
  - Reference:
      - Commands: commands.md
      - Run files: run-files.md
      - Python API: api.md
  - Reproducing the study:
      - The study against the engine: study-vs-engine.md
      - The reproduction runs: reports/reproduction.md
  - Research reports:
      - Meshes and orientation: reports/meshes.md
      - Shapes: reports/shapes.md
      - Stability: reports/stability.md
      - Continuation: reports/continuation.md
      - Viscosity: reports/viscosity.md
      - Faults and restart: reports/faults.md
  - Engineering:
      - Performance: performance.md
      - Accuracy: accuracy.md
      - Security: security.md
      - Architecture: architecture.md
      - Adding a term: adding-a-term.md

# Pages below docs/ that the nav leaves out (data notes linked from the pages above).
not_in_nav: |
  continuation/*.md
  meshes/*.md
  stability/**/*.md

# Every link within docs/ must resolve, anchors included: with strict, a broken one fails
# the build (and CI). Pages name files beside docs/ in backticks, not as links.
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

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
