"""Training: the torch training loop every torch trainer reuses (``loop``), data-parallel
workers (``distributed``) and the torch-free base of network predictors and recipe trainers
(``network_predictor``). Importing this package imports no torch; ``loop`` does."""
