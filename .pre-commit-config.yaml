# The same static checks as CI (.ci/run), run from the project's own venv:
#   pip install -e ".[test,dev]" && pipx install pre-commit && pre-commit install
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
      - id: import-linter
        name: import-linter contracts
        entry: lint-imports
        language: system
        pass_filenames: false
        types: [python]
