"""Controllers: NMPC, real-time iteration, estimation, the safety layer (roadmap step 4).

Controllers call compiled Functions from :mod:`emsmpc.ocp`; they define no physics.
"""
