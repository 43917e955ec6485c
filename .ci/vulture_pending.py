"""TEMPORARY: vulture's findings in files that are being reshaped (vulture --make-whitelist).

Each line names the file and line where the name was defined. Fix the finding (delete the dead
code, or move a genuine false positive to vulture_whitelist.py with its reason), delete its
line here, and delete this file when it is empty (and its entry in pyproject.toml).
"""

ReturnEstimate  # unused class (ground/batch/srm/search.py:28)
model_loaded  # unused variable (ground/missions/runner.py:171)
env_stats  # unused variable (ground/missions/runner.py:173)
_.model_loaded  # unused attribute (ground/missions/runner.py:235)
_.env_stats  # unused attribute (ground/missions/runner.py:276)
novel_routes  # unused function (ground/motion/novelty.py:19)
mvar  # unused variable (tests/test_dpgp_model.py:197)
