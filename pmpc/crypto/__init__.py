"""Paillier helpers shared by fleet owner, robots and coordinator (no plaintext models)."""
