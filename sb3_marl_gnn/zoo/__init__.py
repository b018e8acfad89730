"""Reserved for zoo (docs/design.md, "Layout"); not implemented yet."""
