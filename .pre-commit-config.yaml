# `pre-commit install` once; then ruff checks and formats every commit (as `make lint` does).
# Uses the ruff of the project's .venv, so it needs no download.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format
        language: system
        types: [python]
      - id: mypy
        name: mypy (core, api, query, geometry)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
