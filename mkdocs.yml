site_name: wecjax
site_description: A differentiable, vectorised JAX simulator of a heaving-buoy wave energy converter with a compressible hydraulic power take-off, for piston-ring and cylinder-bore wear.
docs_dir: docs
strict: true
exclude_docs: |
  _griffe/
validation:
  anchors: warn  # a link to a missing heading fails the strict build too
  unrecognized_links: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: "¤"
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  # docs/reference/fused.md includes wecjax/fused/README.md's sections, so the two cannot drift apart.
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              # The docstrings' Sphinx roles (:func:`x`) as optional cross-references.
              - docs/_griffe/sphinx_roles.py:SphinxRoles
            docstring_style: google
            docstring_options:
              # The docstrings document related parameters together ("rtol, atol: ...") and give
              # units, not types, in their descriptions: neither is a mistake here.
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Commands:
          - Overview: usage.md
          - wecjax run: cli/run.md
          - wecjax simulate: cli/simulate.md
          - wecjax site: cli/site.md
          - wecjax optimise: cli/optimise.md
          - wecjax config: cli/config.md
          - wecjax table1: cli/table1.md
      - Python API:
          - Simulating one machine: python/simulate.md
          - Ensembles and Monte Carlo: python/ensembles.md
          - Wear statistics: python/wear.md
          - Design gradients: python/design.md
          - Dask and every core: python/dask.md
  - Theory: theory.md
  - Results:
      - Compressibility and mid-stroke wear: hfo.md
      - Reproduction of the paper: reproduction.md
      - Design optimisation: optimisation.md
      - Lifetime wear at a site: site.md
  - Performance: performance.md
  - Decisions: decisions.md
  - API reference:
      - reference/index.md
      - wecjax.simulate: reference/simulate.md
      - wecjax.results: reference/results.md
      - wecjax.model: reference/model.md
      - wecjax.adjoint: reference/adjoint.md
      - wecjax.solvers: reference/solvers.md
      - wecjax.fused: reference/fused.md
      - wecjax.observables: reference/observables.md
      - wecjax.params: reference/params.md
      - wecjax.config: reference/config.md
      - wecjax.presets: reference/presets.md
      - wecjax.pto: reference/pto.md
      - wecjax.hydro: reference/hydro.md
      - wecjax.radiation: reference/radiation.md
      - wecjax.waves: reference/waves.md
      - wecjax.montecarlo: reference/montecarlo.md
      - wecjax.wear: reference/wear.md
      - wecjax.crossings: reference/crossings.md
      - wecjax.blocked: reference/blocked.md
      - wecjax.spectra: reference/spectra.md
      - wecjax.defaults: reference/defaults.md
      - wecjax.study: reference/study.md
      - wecjax.design: reference/design.md
      - wecjax.site: reference/site.md
      - wecjax.site_design: reference/site_design.md
      - wecjax.site_report: reference/site_report.md
      - wecjax.seastates: reference/seastates.md
      - wecjax.ndbc: reference/ndbc.md
      - wecjax.cluster: reference/cluster.md
