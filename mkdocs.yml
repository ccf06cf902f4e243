site_name: torchcam3d
site_description: Differentiable cameras, multi-view geometry and small differentiable renderers for PyTorch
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
  - Guides:
      - Cameras: cameras.md
      - Conventions: conventions.md
      - Files and scenes (io): io.md
      - Lie groups: lie.md
      - Geometry and optimisation: geometry.md
      - Bundle adjustment: bundle_adjustment.md
      - Rendering: render.md
      - Pose + scene refinement (BARF): barf.md
      - Gaussian-splatting refinement: splat.md
      - Planar alignment: planar.md
      - Visualisation: viz.md
  - Results: results.md
  - Errors: errors.md
  - Testing: testing.md
  - How the code is organised: architecture.md
  - Coming from other libraries: migration.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_source: false
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
              warnings: false
            members_order: source
            show_root_heading: true
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: info
