"""Simulated rigs of thesis ch. 5 as Gymnasium environments (registered on import).

* ``kestrel/MountainCarRock-v0`` (:mod:`firmware_sim.rigs.mountain_car`, §5.3.1): the car
  with a second valley and a rock of strength ``rock_c``;
* ``kestrel/CartPoleWind-v0`` (:mod:`firmware_sim.rigs.cartpole_wind`, §5.3.2): the Barto
  cart-pole with a wind force ``wind_f`` and noise on ψ;
* ``kestrel/HydroCartPole-v0`` (:mod:`firmware_sim.rigs.hydro_cartpole`, §5.3.3): a simulated
  stand-in for the thesis's water-channel rig (not a reproduction of it);
* ``kestrel/IceConcrete-v0`` (:mod:`firmware_sim.rigs.ice_concrete`, §5.4.2): the 2-D world
  of ice above concrete with pits;
* ``kestrel/Toy1D-v0``, ``kestrel/LPPendulum-v0``, ``kestrel/IntruderMonitoring-v0``
  (:mod:`~firmware_sim.rigs.toy1d`, :mod:`~firmware_sim.rigs.pendulum`,
  :mod:`~firmware_sim.rigs.intruder`, §6.2): the chapter-6 domains.

Each module also exposes its dynamics on batches for fast vectorised rollouts
(:mod:`firmware_sim.rigs.rollout`).
"""

from __future__ import annotations

import gymnasium as gym

RIGS = {
    "kestrel/MountainCarRock-v0": ("firmware_sim.rigs.mountain_car:MountainCarRockEnv", 500),
    "kestrel/CartPoleWind-v0": ("firmware_sim.rigs.cartpole_wind:CartPoleWindEnv", 500),
    "kestrel/HydroCartPole-v0": ("firmware_sim.rigs.hydro_cartpole:HydroCartPoleEnv", 500),
    "kestrel/IceConcrete-v0": ("firmware_sim.rigs.ice_concrete:IceConcreteEnv", 100),
    "kestrel/Toy1D-v0": ("firmware_sim.rigs.toy1d:Toy1DEnv", 10),
    "kestrel/LPPendulum-v0": ("firmware_sim.rigs.pendulum:PendulumEnv", 30),
    "kestrel/IntruderMonitoring-v0": ("firmware_sim.rigs.intruder:IntruderEnv", 20),
}


def register() -> None:
    """Register the rigs' ids with Gymnasium (idempotent)."""
    for env_id, (entry, steps) in RIGS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, max_episode_steps=steps)


register()
