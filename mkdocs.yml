site_name: monostereo
site_description: 3D coordinates of a planet's surface from the frames of ONE camera on a moving spacecraft
docs_dir: docs
site_dir: site
strict: true
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Every command: commands.md
  - Reconstruction: reconstruction.md
  - Refinement: refinement.md
  - Strips of many frames: strips.md
  - Simulation: simulation.md
  - Tilt and rotating-body geometry: tilt.md
  - Intersection: intersection.md
  - Error budget: budget.md
  - Spinning body: spin.md
  - Matching: matching.md
  - Dense matching: dense-matching.md
  - Products: products.md
  - Scale and clusters: scale.md
  - Planets and orbits: planets.md
  - "Real data: Apollo 15": real-data-apollo15.md
  - Calibration: calibration.md
  - Python API: api.md
  - What monostereo refuses: robustness.md
  - Figures: figures.md
  - Conventions: conventions.md
  - The paper: paper.md
  - Developing:
      - Developing: developing.md
      - Interfaces: interfaces.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight:
      use_pygments: true
  - pymdownx.superfences
