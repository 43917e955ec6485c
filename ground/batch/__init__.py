"""Batch (offline) reinforcement learning on logged transitions, after thesis ch. 5.

:mod:`ground.batch.transitions` holds the data (flat transition arrays, read from and written
to Minari datasets); :mod:`ground.batch.collect` logs episodes from any Gymnasium environment;
:mod:`ground.batch.mfmc` is Model-Free Monte Carlo policy evaluation (Alg. 4, eqs. 5.5-5.13);
:mod:`ground.batch.models`, :mod:`ground.batch.planning` and :mod:`ground.batch.rbms` are the
model classes, the value-iteration planner and Reward Based Model Search (Alg. 5). Nothing here
imports a simulator: environments arrive as Gymnasium ids or objects, data as Minari datasets.
"""
