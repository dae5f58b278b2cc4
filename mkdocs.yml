# The documentation site: `mkdocs build --strict` (tests/test_docs.py runs it); `mkdocs serve`
# to read it locally. Install with `pip install -e ".[docs]"`.
site_name: dexdash
site_description: Evaluation service for learned bimanual dexterous manipulation policies
docs_dir: docs
exclude_docs: |
  /hooks/

theme:
  name: material
  font: false # no Google Fonts: the site reads on an offline lab network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks/openapi.py
  - docs/hooks/options.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

# Every link and anchor is checked offline; with --strict a warning fails the build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - The 46-dim action: concepts/action.md
      - Observation keys: concepts/observations.md
      - The environment: concepts/environment.md
      - Hand conventions: concepts/hand-conventions.md
      - Tasks: concepts/tasks.md
      - The run plan: concepts/run-plan.md
      - "Real-time evaluation: the policy's thinking time": concepts/timing.md
      - The bundled demo policies: concepts/demo-policies.md
  - Tasks:
      - ball_collect: tasks/ball_collect.md
      - handover: tasks/handover.md
      - lift_box: tasks/lift_box.md
      - packaging: tasks/packaging.md
      - pick_place: tasks/pick_place.md
      - sponge_pick: tasks/sponge_pick.md
      - wipe_plate: tasks/wipe_plate.md
  - How-to guides:
      - Record demos and train: how-to/collect-and-train.md
      - Evaluate a robomimic or DexCap checkpoint: how-to/evaluate-checkpoint.md
      - Robustness under perturbations: how-to/robustness.md
      - Vision policies: how-to/vision-policies.md
      - Train with LeRobot, evaluate in dexdash: how-to/lerobot.md
      - Evaluate a policy served elsewhere: how-to/policy-servers.md
      - Run the evaluation server: how-to/serve.md
      - Run on Ray: how-to/ray.md
      - Secure a server on a lab network: how-to/secure-server.md
      - The real robot: how-to/real-robot.md
      - Label real-robot episodes: how-to/label-episodes.md
      - Blind A/B duels: how-to/duels.md
      - Run a duel at the robot: how-to/duel-at-robot.md
      - The dashboard: how-to/dashboard.md
      - The live viewer: how-to/viewer.md
      - Log to TensorBoard, MLflow or W&B: how-to/trackers.md
      - Share a result (report, CSV): how-to/report.md
  - Reference:
      - HTTP API: reference/http-api.md
      - Python API: reference/python-api.md
      - robomimic compatibility: reference/parity.md
      - Benchmarks: reference/benchmarks.md
  - Development: development.md
