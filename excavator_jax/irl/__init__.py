"""Modular inverse reinforcement learning: the feature dataset, the modules, the lookahead
features of states and of demonstrations, the likelihood, synthetic datasets and inference
(NUTS, MAP, diagnostics, fit records).

Imports ``sim`` and ``core``.
"""
