"""Names vulture reports as unused that are used where it cannot see (read by `make lint`).

Each entry says who uses the name. Add one only for such a use, never to silence dead code.
"""

_.writeable  # numpy reads `ndarray.flags.writeable` (set False to make an array read-only)
_.robust_parsing  # pymavlink's parser reads `MAVLink.robust_parsing`
_.metadata  # Gymnasium reads `Env.metadata` (render modes, fps)
_.secret_key  # pymavlink's MAVLinkSigning reads these three to sign and check messages
_.sign_outgoing
_.link_id
memo  # the `__deepcopy__(self, memo)` protocol names the argument
_.get_all_actions  # pomdp_py's solvers call these on a rollout policy and a belief
_.rollout
_.mpe
missing_ok  # a stand-in for `Path.unlink(missing_ok=...)` keeps its signature
_.commands_sent  # bench_link_faults writes its RunResult fields to --json with dataclasses.asdict
_.model_loaded  # the mission CLI writes MavlinkOutcome fields to its JSON with dataclasses.asdict
_.env_stats  # the same: a MavlinkOutcome field the mission CLI writes with dataclasses.asdict
