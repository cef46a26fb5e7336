# The documentation site: `mkdocs build --strict` (pip install -e '.[docs]'); the
# tutorials run during the build (docs/hooks.py).
site_name: openmm-gran
site_description: Grain-level mechanics of model granular materials (DEM on OpenMM, contact-network probes)
site_author: The openmm-gran developers
site_url: https://openmm-gran.github.io/openmm-gran/
repo_url: https://github.com/openmm-gran/openmm-gran
repo_name: openmm-gran/openmm-gran
edit_uri: edit/main/docs/
copyright: Copyright &copy; The openmm-gran developers, MIT license
docs_dir: docs
site_dir: build/site  # ignored by git
exclude_docs: |
  hooks.py
  griffe_prose.py
  figures/render_ovito.py
  figures/*.json

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: blue grey

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_prose.py:ProseDocstrings
            # the docstrings are prose (units, conventions, references), not Google/NumPy
            # sections: rendered as Markdown, never parsed, so that an imperfect one
            # cannot break the strict build
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            heading_level: 2
            inherited_members: false
            show_if_no_docstring: true

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - tutorials/index.md
      - Assemble and probe: tutorials/assemble_and_probe.md
      - Triaxial test with reversals: tutorials/triaxial_reversals.md
      - A study on Dask and SLURM: tutorials/study_dask_slurm.md
      - Disks and stress probes: tutorials/disks_stress_probes.md
      - Exchange with LAMMPS and OVITO: tutorials/exchange_lammps_ovito.md
  - Concepts:
      - What is inside: OVERVIEW.md
      - Contact model: concepts/contact-model.md
      - Time step: concepts/time-step.md
      - Cell and servo: concepts/cell-servo.md
      - Equilibrium criteria: concepts/equilibrium.md
      - Pinned network and moduli: concepts/probes.md
      - Units and signs: concepts/units.md
      - File formats: FORMATS.md
      - JSON outputs: OUTPUTS.md
      - Disks (2D): DISKS.md
      - Studies: STUDIES.md
      - Exchange: EXCHANGE.md
      - Assembly recipes: RECIPES.md
      - Pluviation: PLUVIATION.md
      - Architecture: ARCHITECTURE.md
      - The time step, exactly: ENGINE.md
      - Probes, all conventions: PROBES.md
      - References: REFERENCES.md
  - API reference:
      - openmm_gran: api/openmm_gran.md
      - probes: api/probes.md
      - protocols: api/protocols.md
  - Reproductions:
      - Gallery: gallery.md
      - The table: REPRODUCTIONS.md
      - Cohesive compaction: COHESIVE.md
  - Performance and validation:
      - Performance: PERFORMANCE.md
      - Validation: VALIDATION.md
      - Testing: TESTING.md
      - OpenMM notes: OPENMM_NOTES.md
