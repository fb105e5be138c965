site_name: hoid-fsim
site_description: Online identification of a pilot's manual-control behaviour and detection of adaptation
docs_dir: docs
# build with `mkdocs build --strict` (as .ci/run does): every warning below fails the build
nav:
  - Home: index.md
  - Command line: cli.md
  - "The monitor: estimators and detectors": detectors.md
  - Results and benchmarks: results.md
  - The bus: bus.md
  - Scaling: scaling.md
  - Security: security.md
  - Ground stations: ground-stations.md
  - A human in the loop: human.md
  - The station: station.md
  - The task and the simulated pilot: task.md
  - The airframe: airframe.md
  - Architecture: architecture.md
  - API reference: api.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
