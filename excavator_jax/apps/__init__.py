"""The applications: the ``excavator-jax`` command line (``cli``, ``arguments``, ``commands``) and
teleoperation (``teleop``). Nothing below imports them."""
