"""Reserved for maddpgv2 (DESIGN.md layout); not implemented yet."""
