"""YAML descriptions of robots, fleets and scenarios, and the one loader that validates them."""
