site_name: ftfosmc
site_description: A companion-computer quadrotor controller (fixed-time fractional-order sliding mode control) over MAVLink
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Using it:
      - Flight phases and verdict: flight.md
      - Software in the loop: sitl.md
      - Telemetry, logs and replay: telemetry.md
      - Campaigns and tuning: campaigns.md
      - Fan bench: bench.md
      - The ground-station link: ground-station.md
      - PX4's jMAVSim as the board: jmavsim.md
      - ArduPilot as the board: ardupilot.md
      - Parameters: parameters.md
      - Configuration reference: configuration.md
      - Python API: api.md
  - How it works:
      - Architecture: architecture.md
      - The paper's equations: paper.md
      - The plant: plant.md
      - The controller: controller.md
      - State estimation: estimation.md
  - Measurements:
      - Benchmarks: benchmarks.md
      - The compiled hot path: hot-path.md
  - Design decisions:
      - Robust flight: robust-flight.md
      - A trusted link: link-trust.md
  - Development: development.md
