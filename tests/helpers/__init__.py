"""What the tests share: real servers and processes, tiny checkpoints and datasets, waits.

Imported as `tests.helpers.<module>` (pytest puts the repository root on `sys.path`, see
`pythonpath` in pyproject.toml).
"""
