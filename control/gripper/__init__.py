"""The Robotiq 2F-85: over the Robotiq URCap socket, and simulated."""
