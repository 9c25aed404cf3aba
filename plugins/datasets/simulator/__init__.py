"""The simulator behind the synthetic data sets: roads, the lead's plan, an IDM ego that reacts to it, traffic, re-simulation."""
