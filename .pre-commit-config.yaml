# pre-commit install   (once; then every commit runs what CI runs before the tests)
# The hooks use the pinned tools of the "lint" extra: pip install -e ".[test,lint]"
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy (the public API, pyproject.toml)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
