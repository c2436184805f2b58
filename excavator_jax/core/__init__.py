"""The ground floor: errors, files, the compilation cache, keys and random bits, host arrays
onto the device, the names the command line offers, statistics, devices and resumable stages.

Nothing here imports the rest of the package, and nothing here imports JAX at import time
except the modules that compute with it (``keys``, ``rng``, ``host``), so the command line can
read ``names`` and ``errors`` before JAX's backend starts.
"""
