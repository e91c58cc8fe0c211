# The documentation site: `pip install -r docs/requirements.txt` (a virtual environment of its own), then
# `mkdocs serve` to read it at http://127.0.0.1:8000, or `mkdocs build --strict --site-dir DIR` to build it.
# The pages are plain Markdown that GitHub renders as well; docs/hooks.py brings the repository files
# outside docs/ that the pages link to (the figures in figures/) into the site.
site_name: IBC, reset-free RL in CleanRL style
site_description: >-
  A CleanRL-style reference implementation of IBC, Demonstration-free Autonomous Reinforcement Learning
  via Implicit and Bidirectional Curriculum (Kim, Cho & Kim, ICML 2023)
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - navigation.expand
    - navigation.top
    - navigation.tracking
    - search.highlight
    - search.suggest
    - content.code.copy
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      primary: indigo
      accent: teal
      toggle:
        icon: material/brightness-7
        name: Switch to dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      primary: indigo
      accent: teal
      toggle:
        icon: material/brightness-4
        name: Switch to light mode
plugins:
  - search
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
  requirements.txt
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - footnotes
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - toc:
      permalink: true
      # GitHub's anchors (lower case, punctuation dropped, spaces to hyphens, non-ASCII kept), so that
      # a link to a heading works on GitHub and on the site alike
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
nav:
  - Home: index.md
  - Algorithms:
      - IBC (SAC): ibc.md
      - IBC with C-learning: ibc_c_learning.md
  - Environments: environments.md
  - Long runs: long-runs.md
  - Reproducing: reproducing.md
  - Benchmarks: benchmarks.md
  - Departures: departures.md
  - Results:
      - Point-U-Maze ablation: results/point-u-maze-ablation.md
      - Point-U-Maze, the study of c: results/c-study.md
      - SawyerDoor and Tabletop (EARL): results/earl.md
      - FetchPush: results/fetchpush.md
      - SawyerDoor, the two ablations: results/door-ablations.md
