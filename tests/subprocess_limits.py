"""Hang guards for tests that start a fresh Python.

A cold `import torch` on this class of machine has taken over 100 s when the disk is busy (another job's
checkpoints, a pip install), so the guard is sized to catch a hang, not to time a start.
"""

FRESH_PYTHON_TIMEOUT_S = 600
