"""The mission planner (thesis §3.2.3, §3.3.3): POMDP forward search over the helicopter's
moves against the targets' forecast beliefs.

:mod:`~ground.planner.problem` states one planning problem (actions, rewards, observation
model), :mod:`~ground.planner.search` solves it by depth-limited expectimax — its levels'
disc statistics in :mod:`~ground.planner.disc_level`, the level above the fringe kept as
belief ids by :mod:`~ground.planner.level_ids`, the fringe level compiled in
:mod:`~ground.planner.fringe_kernel` — (:mod:`~ground.planner.reference`: the same
recursion node by node, for tests), and
:mod:`~ground.planner.policies` builds the planners the thesis compares (DPGP, Markov,
pursuit, naive pursuit) with :func:`~ground.planner.policies.make_planner`.
"""
