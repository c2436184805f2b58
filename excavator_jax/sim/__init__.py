"""The simulator: the MJX scene and its kinematic chain, terrain, signed distances, the
environment's settings, LHS scenarios and the environment itself (``reset``/``step``/mask).

Imports only ``core``.
"""
