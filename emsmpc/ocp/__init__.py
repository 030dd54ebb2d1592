"""Optimal-control layer: references, costs, transcriptions, solvers (roadmap step 3).

Takes CasADi Functions from :mod:`emsmpc.models`; never imports controllers or sim.
"""
