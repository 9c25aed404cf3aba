"""Closed-loop driver simulation over a whole recording's route (``followme simulate``).

``rollout`` drives D simulated drivers behind the lead (its recorded plan or an edited one) with
the other vehicles replayed; ``features`` measures a driven trace frame by frame (central
differences) and places it on the lead's path; ``collisions`` tests oriented vehicle boxes;
``measures`` summarises rollouts per candidate for route designers. Import the modules directly,
e.g. ``from followme_core.simulation.rollout import simulate``. Numpy only (no torch).
"""
