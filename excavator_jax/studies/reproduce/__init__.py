"""``excavator-jax reproduce``: the paper's protocol end to end (``protocol``) and its report
(``report``)."""
