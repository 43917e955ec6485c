"""What would be hardware or other people's firmware: the charger test stand and its packs
(:mod:`firmware_sim.charger`), the world of moving targets (:mod:`firmware_sim.world`) and the
helicopter with its MAVLink endpoint (:mod:`firmware_sim.heli`)."""
