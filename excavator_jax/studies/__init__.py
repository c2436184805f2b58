"""The studies built on runs: the paper's reproduction (``reproduce``), the test of its claims
over seeds (``study``), simulation-based calibration (``calibrate``) and the report's figures
(``plots``).

Imports ``runs`` and everything below.
"""
