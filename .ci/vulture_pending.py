"""TEMPORARY: vulture's findings in files that are being reshaped (vulture --make-whitelist).

Each line names the file and line where the name was defined. Fix the finding (delete the dead
code, or move a genuine false positive to vulture_whitelist.py with its reason), delete its
line here, and delete this file when it is empty (and its entry in pyproject.toml).
"""

commands_sent  # unused variable (benchmarks/bench_link_faults.py:63)
_.tied  # unused method (ground/batch/srm/policies.py:193)
ReturnEstimate  # unused class (ground/batch/srm/search.py:28)
model_loaded  # unused variable (ground/missions/runner.py:171)
env_stats  # unused variable (ground/missions/runner.py:173)
link_stats  # unused variable (ground/missions/runner.py:174)
_.model_loaded  # unused attribute (ground/missions/runner.py:231)
_.env_stats  # unused attribute (ground/missions/runner.py:276)
_.link_stats  # unused attribute (ground/missions/runner.py:277)
_.last_life  # unused attribute (harness/demo.py:133)
_.last_life  # unused attribute (harness/demo.py:149)
save_minari  # unused function (harness/experiments/ch5_data.py:60)
_.mean_loss  # unused property (kestrel/mavlink/faultproxy.py:81)
RewardModel  # unused class (kestrel/mission/rewards.py:23)
mvar  # unused variable (tests/test_dpgp_model.py:197)
