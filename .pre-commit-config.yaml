# pre-commit hooks (`pip install pre-commit && pre-commit install`): the same checks as `make lint`.
# The hook runs the ruff of the project's environment (.venv, pinned in requirements.txt), so it fetches nothing.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
