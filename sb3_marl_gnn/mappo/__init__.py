"""Reserved for mappo (DESIGN.md layout); not implemented yet."""
