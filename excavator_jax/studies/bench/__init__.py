"""``excavator-jax bench``: the library timed against native peers, in one process.

The native peer it compares against: the environment and the IRL agent in NumPy and
``mujoco.batch`` (``native``), on the scene's signed distances in NumPy (``geometry``).
"""
