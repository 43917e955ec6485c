"""The thesis's experiments on simulated rigs: data are collected from :mod:`firmware_sim.rigs`,
learned by :mod:`ground.batch`, and the learned policies are rolled out on the rigs again
for their true returns. ``kestrel-lab rbms …`` runs the chapter-5 experiments."""
