"""Running agents: the episode pool program, chunked rollouts over devices, demonstration sets,
evaluation with confidence intervals, demonstrations to fits, and the loaders that turn the
library's files into agents.

Imports ``agents``, ``irl``, ``sim`` and ``core``.
"""
