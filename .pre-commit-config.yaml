# The same lint as CI (`make lint`, run by .ci/run): ruff check on the same folders, with the
# ruff of the project's venv and the rules in pyproject.toml, so the hook and CI cannot drift.
# Set up once per clone: `.venv/bin/pre-commit install` (after `make setup`).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check (make lint)
        entry: .venv/bin/ruff check stillbox_gen trainer tests bench
        language: system
        types: [python]
        pass_filenames: false
