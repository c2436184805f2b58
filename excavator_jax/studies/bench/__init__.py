"""``excavator-jax bench``: the library timed against native peers, in one process.

The runner (``suite``: ``run_bench``, ``headline``) and its sizes and agent (``config``); the
comparisons it runs: the IRL agent's evaluation and its scaling curves (``eval_irl``,
``scaling``), the environment's batched decisions (``env_steps``) and NUTS by BlackJAX against
NumPyro's (``nuts``), each side timed in turn (``timing``); and the native peer they compare
against: the environment and the IRL agent in NumPy and ``mujoco.batch`` (``native``), on the
scene's signed distances in NumPy (``geometry``). NumPyro is optional
(``pip install "excavator_jax[bench]"``): only the ``nuts`` comparison needs it.
"""
