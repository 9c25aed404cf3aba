"""Training: the torch training loop every torch trainer reuses (``loop``), data-parallel
workers (``distributed``) and the torch-free base of network predictors and recipe trainers
(``network_predictor``). Importing this package imports no torch; ``loop`` does."""

#: A training run's files in its folder (``loop`` writes them): checkpoint, per-epoch log, settings.
STATE_FILE = "train_state.pt"
LOG_FILE = "train_log.jsonl"
CONFIG_FILE = "train_config.json"
