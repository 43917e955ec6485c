"""Simulated helicopter with a MAVLink 2 endpoint (:class:`firmware_sim.heli.sim.HeliSim`)."""
