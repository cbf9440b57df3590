"""The preference loop and its parts: value types (trajectories, queries, answers), simulated users, the
metrics, and the loop that proposes, answers, updates and logs."""
