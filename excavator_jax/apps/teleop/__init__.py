"""Teleoperation: the key and gamepad bindings (``keys``, importable without JAX), the headless
recorder (``recorder``), the window (``window``) and a session that drives one scenario and
records it (``session``)."""
