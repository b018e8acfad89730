"""Reserved for mappo (docs/design.md, "Layout"); not implemented yet."""
