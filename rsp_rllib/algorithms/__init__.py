"""Algorithms: MAPPO (+ RSP) on RLlib's PPO."""
