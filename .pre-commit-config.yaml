# pre-commit hooks: the lint and format checks of .ci/run on the files a commit touches.
#   pip install -e ".[dev]" && pre-commit install      (once per clone)
#   pre-commit run --all-files                          (every file, as CI checks them)
# ruff is pinned to the version of the dev extra in pyproject.toml (tests/test_tooling.py checks
# that the two agree); the hooks install it into pre-commit's own environment from PyPI.
minimum_pre_commit_version: "3.5.0"
default_language_version:
  python: python3
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        types_or: [python, pyi]
        files: ^(rmpc_env|controllers|benchmarks|tests)/
        require_serial: true
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        types_or: [python, pyi]
        files: ^(rmpc_env|controllers|benchmarks|tests)/
        require_serial: true
