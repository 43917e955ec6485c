"""The ground station: motion-pattern models (:mod:`ground.motion`: DPGP of thesis ch. 3 and
its baselines) and missions flown over MAVLink (:mod:`ground.missions`)."""
