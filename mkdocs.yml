site_name: uavlink
site_description: Communication-aware multi-UAV relay deployment, from the simulated world to MAVLink flight
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/cli_reference.py
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn
nav:
  - Home: index.md
  - Tutorials:
      - Train a policy: tutorials/train.md
      - Evaluate it: tutorials/evaluate.md
      - Fly it through MAVLink: tutorials/fly.md
  - How-to guides:
      - Split a launch across machines: how-to/split-launch.md
      - Run the vehicles in their own processes: how-to/vehicle-processes.md
      - Fly over a lossy MAVLink link: how-to/lossy-link.md
      - Run sweeps on Ray: how-to/sweeps.md
      - Reproduce the paper: how-to/reproduce.md
      - Fuzz the stack: how-to/fuzz.md
      - Measure flight fidelity: how-to/fidelity.md
  - Reference:
      - Command line: reference/cli.md
      - Mission files: reference/missions.md
      - Wire formats: reference/wire-formats.md
      - Run directory: reference/run-directory.md
      - Exit codes and interrupts: reference/exit-codes.md
      - The results folder: reference/results-layout.md
      - Dependencies: reference/dependencies.md
  - Explanation:
      - Design: explanation/design.md
      - Architecture: explanation/architecture.md
      - Performance: explanation/performance.md
      - The CTDE method: explanation/ctde.md
      - Determinism and replay: explanation/determinism.md
      - Security: explanation/security.md
  - Results:
      - The policy table: results/policy.md
      - Screens and confirms: results/screens.md
      - Flight measurements: results/flight.md
