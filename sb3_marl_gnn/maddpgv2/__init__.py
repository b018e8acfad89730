"""Reserved for maddpgv2 (docs/design.md, "Layout"); not implemented yet."""
