# The checks CI runs (.ci/run), before each commit: `pip install pre-commit && pre-commit install`.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
      - id: ruff-format
  - repo: local
    hooks:
      - id: import-linter
        name: import-linter (the package's layers, see README Design)
        entry: lint-imports
        language: system
        pass_filenames: false
        types: [python]
