"""TEMPORARY: vulture's findings in files that are being reshaped (vulture --make-whitelist).

Each line names the file and line where the name was defined. Fix the finding (delete the dead
code, or move a genuine false positive to vulture_whitelist.py with its reason), delete its
line here, and delete this file when it is empty (and its entry in pyproject.toml).
"""

