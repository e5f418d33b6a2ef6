# pre-commit install: the checks CI runs first (.ci/run), on every commit.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff-check
      - id: ruff-format
  - repo: local
    hooks:
      - id: import-linter
        name: layer contract (import-linter)
        entry: lint-imports
        language: system
        pass_filenames: false
        types: [python]
