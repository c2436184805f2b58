"""The agents: the policy interface (``policy``), the modular-IRL agent with θ as data
(``modular``), the demonstrators (``expert``, ``human``) and behaviour cloning (``bc``).

Imports ``irl``, ``sim`` and ``core``; no agent imports another.
"""
