"""Reserved for zoo (DESIGN.md layout); not implemented yet."""
