"""``excavator-jax study``: the paper's claims tested over pipeline seeds (``protocol``), who plays
which held-out episodes (``runs``), the human-like operator as a second data source
(``human_source``), the numbers (``record``) and the verdicts (``report``)."""
