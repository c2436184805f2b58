"""``excavator-jax reproduce``: the paper's protocol end to end (``protocol``), its evaluations in
blocks of runs (``blocks``) and its report (``report``)."""
