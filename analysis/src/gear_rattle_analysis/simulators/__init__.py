"""Simulators that generate run-sets for validation campaigns.

:mod:`.foreign_rig` is an independent simulator written from the seed paper alone: it imports
nothing of the analysis (except :func:`.foreign_rig.crosscheck_geometry`, which compares), so that
run-sets from it show whether the analysis is tuned to the project's own simulated rig
(:mod:`gear_rattle_analysis.rig_sim`, driven through :mod:`gear_rattle_analysis.hidden`).
"""

__all__: list[str] = []
