"""Simulated helicopter with a MAVLink 2 endpoint (:class:`firmware_sim.heli.sim.HeliSim`),
split by job: endpoint (link, signing, tlog), commands / guidance / microservices (what the
ground station sends, one dispatch table), telemetry, failsafe, battery and episodes (the
world behind the camera)."""
